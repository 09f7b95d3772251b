"""Capture rendering: scene loading, band loop, outputs (``python -m simcapture.render SCENE.xml``).

Importing this package imports no Mitsuba; :class:`CaptureSession` selects the variant
(:func:`simcapture.variants.set_variant`) and registers the ``filmplane`` sensor and the
``lensfollow`` integrator when it loads a scene. To load a scene file with plain Mitsuba, call
:func:`register_plugins` first.
"""

from .params import PARAMETERS, CaptureParams, ParameterError, parse_defines, resolve_params

__all__ = ["CaptureSession", "CaptureParams", "ParameterError", "PARAMETERS", "parse_defines", "resolve_params",
           "register_plugins"]


def register_plugins(variant: str | None = None) -> str:
    """Select the mono variant (unless ``variant``) and register ``filmplane`` and ``lensfollow``."""
    import mitsuba as mi

    from simcapture.variants import set_variant

    if variant is not None:
        mi.set_variant(variant)
    elif mi.variant() is None:
        set_variant("mono")
    from simcapture.camera import filmplane

    from . import integrator

    filmplane.register()
    integrator.register()
    return mi.variant()


def __getattr__(name):
    if name == "CaptureSession":
        from .session import CaptureSession

        return CaptureSession
    raise AttributeError(name)
