"""simcapture.optics: lens surfaces, materials, presets, exact numpy ray tracing, paraxial and focus
solvers, Fresnel folding and tessellation (pure numpy, float64; Mitsuba is imported only inside
``LensMesh.to_mitsuba``).

Quick use::

    from simcapture.optics import get_lens, LENSES, get_material
    lens = get_lens("peng2019_3mm_folded")          # orientation="literal" (default) | "scene_asphere" (*_turned)
    from simcapture.optics.trace import trace_rays
    from simcapture.optics.paraxial import paraxial
    from simcapture.optics.focus import best_focus
    from simcapture.optics.mesh import tessellate

Units: mm, optical axis +z, light from the scene travels +z, the lens' first vertex at z = 0.
"""

from .lens import ApertureStop, Lens, LensDataError, Surface, build_lens, lens_from_dict
from .materials import MATERIALS, Material, WavelengthRangeError, get_material
from .presets import DATA_LENSES, LENSES, get_lens
from .surfaces import EvenAsphere, SurfaceDomainError

__all__ = ["ApertureStop", "Lens", "LensDataError", "Surface", "build_lens", "lens_from_dict", "MATERIALS",
           "Material", "WavelengthRangeError", "get_material", "DATA_LENSES", "LENSES", "get_lens", "EvenAsphere",
           "SurfaceDomainError"]
