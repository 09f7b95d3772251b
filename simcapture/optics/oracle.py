"""Bridge to optiland, the independent optics library used as an oracle in tests and benchmarks.

optiland is a test-only dependency (``pip install .[test]``); it is imported inside the function.
The simcapture lens becomes an optiland ``Optic`` of even-asphere surfaces with the same vertex
spacing, the index of each medium at one wavelength (``IdealMaterial``), the entrance pupil equal to
the stop diameter with the stop on the first surface, and an image plane ``image_gap_mm`` behind the
last vertex. Units: mm (optiland's), wavelengths passed in nm and converted to optiland's µm.
"""

from __future__ import annotations

import math

__all__ = ["to_optiland"]


def to_optiland(lens, wavelength_nm: float, image_gap_mm: float, *, object_distance_mm: float = math.inf,
                fields_deg=(0.0,)):
    """The refractive ``lens`` as an optiland ``Optic`` (object at ``object_distance_mm``; inf: at infinity).

    ``fields_deg`` are field angles. Raises ``ImportError`` naming the extra when optiland is missing.
    """
    try:
        import optiland.backend as be
        from optiland import optic
        from optiland.materials import IdealMaterial
    except ImportError:
        raise ImportError("to_optiland needs optiland, a test-only dependency: pip install '.[test]'") from None

    op = optic.Optic()
    op.surfaces.add(index=0, radius=be.inf, thickness=be.inf if math.isinf(object_distance_mm) else object_distance_mm)
    for i, s in enumerate(lens.surfaces):
        g = s.geometry
        nxt = lens.surfaces[i + 1].z_vertex_mm - s.z_vertex_mm if i + 1 < len(lens.surfaces) else image_gap_mm
        op.surfaces.add(index=i + 1, surface_type="even_asphere", radius=g.radius_mm, conic=g.conic,
                        coefficients=[0.0, *g.aspheric], thickness=nxt,
                        material=IdealMaterial(float(s.material_after.n(wavelength_nm))), is_stop=(i == 0))
    op.surfaces.add(index=len(lens.surfaces) + 1)
    op.set_aperture(aperture_type="EPD", value=lens.stop.diameter_mm)
    op.fields.set_type(field_type="angle")
    for f in fields_deg:
        op.fields.add(y=f)
    op.wavelengths.add(value=wavelength_nm / 1000, is_primary=True)
    return op
