"""Renderers the dataset job can drive, behind one small protocol.

A renderer is created **once per worker** from ``(method, scene, defines)`` and kept loaded between
samples; each sample calls::

    record = renderer.capture(image, out_dir, seed, overrides)

which writes the capture file set (``capture_raw.exr``, ``capture_rgb.exr``, ``gt_rgb.exr``,
``capture.png``, ``gt.png``, ``capture.json``; docs/ARCHITECTURE.md "Render API") into ``out_dir``
and returns the ``capture.json`` content (with ``time_s`` and ``mc_rel_error``).

Registry (``RENDERERS``):

=========== ===================================================================================
method      renderer
=========== ===================================================================================
``trace``   :class:`simcapture.render.CaptureSession`: Mitsuba path tracing through the lens
``fast``    :class:`simcapture.render.CaptureSession` with the PSF-based fast image formation
``analytic`` :class:`simcapture.dataset.analytic.AnalyticRenderer`: an ideal lens with a Gaussian
            PSF and the sensor/ISP chain in closed form. No Monte Carlo (error 0), milliseconds per
            sample: for previews, for the job's own tests, and to measure the job's overhead. It
            is *not* the thin-plate simulator.
=========== ===================================================================================
"""

from __future__ import annotations

import os
from typing import Protocol

__all__ = ["Renderer", "RENDERERS", "make_renderer", "CAPTURE_FILES"]

#: Files every renderer writes into a sample folder.
CAPTURE_FILES = ("capture_raw.exr", "capture_rgb.exr", "gt_rgb.exr", "capture.png", "gt.png", "capture.json")


class Renderer(Protocol):
    def capture(self, image, out_dir: os.PathLike, seed: int, overrides: dict) -> dict: ...


def _session(method: str):
    def make(scene: str, defines: dict[str, str]):
        try:
            from simcapture.render import CaptureSession
        except ImportError as exc:
            raise RuntimeError(f"render.method {method!r} needs simcapture.render.CaptureSession, which cannot be "
                               f"imported here ({exc}); use method 'analytic' or install the render stage") from None
        # method "fast": CaptureSession builds its PSF map inside the first capture (a minute or more),
        # so a worker's first fast sample carries that cost in its render time; later ones reuse it.
        return _SessionAdapter(CaptureSession(scene, defines=dict(defines), method=method))
    return make


class _SessionAdapter:
    """A loaded :class:`simcapture.render.CaptureSession`; the plan already put the display pose into
    the session's defines and left only its per-capture overrides (``exposure_s``, ``iso``)."""

    def __init__(self, session):
        self.session = session

    def capture(self, image, out_dir, seed, overrides):
        return self.session.capture(image=image, out_dir=out_dir, seed=seed, overrides=dict(overrides))


def _analytic(scene: str, defines: dict[str, str]):
    from .analytic import AnalyticRenderer

    return AnalyticRenderer(scene, defines)


RENDERERS = {"trace": _session("trace"), "fast": _session("fast"), "analytic": _analytic}


def make_renderer(method: str, scene: str, defines: dict[str, str]) -> Renderer:
    """Create the renderer of ``method`` for ``scene`` and ``defines`` (loads the scene once)."""
    try:
        factory = RENDERERS[method]
    except KeyError:
        raise ValueError(f"render.method: got {method!r}, expected one of {sorted(RENDERERS)}") from None
    return factory(scene, dict(defines))
