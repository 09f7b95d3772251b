"""Tessellation of a lens into closed, watertight triangle meshes with analytic vertex normals.

Each solid element (two surfaces with a medium other than air between them) becomes one closed
shell: front surface, back surface and the cylindrical rim at their common semi-aperture; folded
(Fresnel) surfaces add their risers and valley fillets as real geometry. Units mm, the lens' first
vertex at z = 0, float64 here (float32 only in ``to_mitsuba``).

Sampling (a tolerance ``sag_tolerance_mm``, default 1e-4 mm = 0.1 um, split half/half):

* **Rings** (radial). Every surface profile is a chain of pieces (one smooth piece for an
  asphere; zone profiles, risers and fillets for a folded surface). On a smooth piece the chord
  error of a linear interpolant is ``|h''| dr^2 / 8``: rings are placed by equidistributing
  ``sqrt(|h''|)`` (``dr`` small where the curvature is high) so that each segment errs by at most
  ``tol/2``. Riser lines need their two end rings; fillet arcs get an angular step
  ``2 acos(1 - tol/(2 rho))``.
* **Segments** (azimuthal). A chord over an angle ``2 pi/M`` at radius r cuts inside the circle by
  ``r (1 - cos(pi/M))``; the sag error this causes is that times ``|h'|`` on the optical zones, and
  that times the radial component ``|n_r|`` of the unit normal (the distance to the profile curve) on
  risers, fillets and the rim. Each ring gets the smallest multiple of 8 that keeps this under
  ``tol/2`` for both strips it bounds (so a strip's coarser ring meets the finer one's requirement),
  neighbouring rings differ by at most a factor 2, and counts follow the local need (a fillet at a
  valley does not force its count on the smoother zone beyond). Two rings of different counts are
  stitched by merging their vertex angles (a zipper: every triangle has two vertices on one ring and
  one on the other, no T-junctions), so the mesh stays conforming.
* **Sharp edges** (crests where a riser meets the next zone, the rim) are duplicated rings: same
  positions, each side with its own analytic normal -- the interpolated shading normal does not
  smear across a riser. Welding coincident positions gives a closed 2-manifold (every edge in
  exactly two faces), which ``LensMesh.check_watertight`` verifies.

The achieved error is *measured* (``max_sag_error_mm``): the vertical distance between triangle
points (edge midpoints and centroids) and the analytic sag on the optical zones, and the distance to
the profile curve (line / circle) on risers and fillets.

Triangles are wound counter-clockwise seen from outside: geometric normals point out of the solid,
the same way as the vertex normals (Mitsuba's dielectric refracts about the interpolated shading
normal and takes its side from it).

A closed shell has one inside medium, so this needs one glass. A multi-glass lens (cemented doublets,
several glasses) is meshed per interface instead (:func:`tessellate_interfaces`): every surface an open
mesh with the same ring / segment rules, normals toward the medium in front of it, each face tagged with
its surface; :func:`edge_annuli` adds the absorbing rings outside the clear apertures.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from .lens import Lens, Surface

__all__ = ["LensMesh", "FlatFace", "flat_end_face", "tessellate", "tessellate_interfaces", "edge_annuli", "surface_rings", "Piece", "stop_annulus",
           "unmeshable_reason", "interface_mesh_reason"]

_BASE_SEGMENTS = 8
#: BVH quality (not accuracy): on a smooth piece no ring step exceeds this fraction of its outer radius,
#: and rings off the axis get at least ``_MIN_SEGMENTS`` segments (chord 2 pi r / 32 ~ 2 steps). Without it a
#: flat or gently curved surface is one fan of ~2000 slivers spanning the clear aperture (the folded plate's
#: plane front), whose overlapping bounding boxes make every ray test hundreds of triangles.
_MAX_RADIAL_STEP_REL = 0.1
_MIN_SEGMENTS = 32
#: a zipper strip (ring counts neither equal nor doubling outward) only where the outer ring's chord sagitta is at
#: most this fraction of the radial gap: its inner vertices then lie well inside the outer chords (no slivers)
_MAX_SAGITTA_GAP = 0.25
#: innermost ring of the geometric refinement, relative to the piece's outer radius (the fan inside is tiny)
_MIN_RADIUS_REL = 1e-3


@dataclass(frozen=True)
class Piece:
    """One smooth piece of a surface profile, ``r_a <= r <= r_b``.

    ``kind``: ``"smooth"`` (evaluate with the geometry's own formula ``index``), ``"line"`` or
    ``"arc"`` (``center`` (r, h), ``radius``); ``sharp_start``: the profile has a corner at ``r_a``
    (duplicate ring there).
    """

    kind: str
    r_a: float
    r_b: float
    index: int = 0
    sharp_start: bool = False
    center: tuple[float, float] | None = None
    radius: float | None = None


def _pieces(surface: Surface) -> list[Piece]:
    g = surface.geometry
    if hasattr(g, "pieces"):
        return g.pieces()
    return [Piece("smooth", 0.0, surface.semi_aperture_mm)]


def _piece_eval(surface: Surface, piece: Piece, r: np.ndarray):
    g = surface.geometry
    if hasattr(g, "piece_eval"):
        return g.piece_eval(piece, r)
    return g.eval(r)


def _radii_for_piece(surface: Surface, pc: Piece, tol: float) -> np.ndarray:
    if pc.r_b <= pc.r_a:
        return np.array([pc.r_a])
    if pc.kind == "line":
        return np.array([pc.r_a, pc.r_b])
    if pc.kind == "arc":
        # angles of the end points on the circle, uniform angular steps
        rc, hc = pc.center
        rho = pc.radius
        dth = 2.0 * np.arccos(max(-1.0, 1.0 - tol / rho))
        a0 = np.arcsin(np.clip((pc.r_a - rc) / rho, -1, 1))
        a1 = np.arcsin(np.clip((pc.r_b - rc) / rho, -1, 1))
        n = max(1, int(np.ceil(abs(a1 - a0) / dth)))
        r = rc + rho * np.sin(np.linspace(a0, a1, n + 1))
        r[0], r[-1] = pc.r_a, pc.r_b
        return r
    # smooth: equidistribute sqrt(|h''|) so that |h''| dr^2 / 8 <= tol on each segment
    rr = np.linspace(pc.r_a, pc.r_b, 4001)
    h2 = np.abs(_piece_eval(surface, pc, rr)[2])
    # use the local maximum over neighbours (safety against under-sampling curvature peaks)
    h2 = np.maximum.reduce([h2, np.roll(h2, 1), np.roll(h2, -1)])
    dens = np.sqrt(h2 / (8.0 * tol)) + 1e-12
    cum = np.concatenate([[0.0], np.cumsum(0.5 * (dens[1:] + dens[:-1]) * np.diff(rr))])
    n = max(1, int(np.ceil(cum[-1])))
    r = np.interp(np.linspace(0.0, cum[-1], n + 1), cum, rr)
    r[0], r[-1] = pc.r_a, pc.r_b
    return _bvh_refine(r)


def _bvh_refine(r: np.ndarray) -> np.ndarray:
    """Radii ``r`` (increasing) with rings added so that no step exceeds ``_MAX_RADIAL_STEP_REL`` of its outer
    radius (down to ``_MIN_RADIUS_REL`` of the outermost): a geometric grid merged in. Extra rings lie on the
    analytic surface, so they only lower the sag error; they bound the triangles' aspect for the BVH."""
    r_a, r_b = float(r[0]), float(r[-1])
    q = 1.0 - _MAX_RADIAL_STEP_REL
    k = np.arange(1, int(np.ceil(np.log(_MIN_RADIUS_REL) / np.log(q))) + 1)
    g = r_b * q ** k
    g = g[g > max(r_a, _MIN_RADIUS_REL * r_b)]
    if not g.size:
        return r
    out = np.unique(np.concatenate([r, g]))
    # drop grid radii closer than 1e-3 of a step to an existing ring (no degenerate strips)
    keep = np.concatenate([[True], np.diff(out) > 1e-3 * _MAX_RADIAL_STEP_REL * out[1:]])
    keep[-1] = True
    out = out[keep]
    out[0], out[-1] = r_a, r_b
    return out


@dataclass
class _Ring:
    r: float
    z: float
    nr: float  # normal (radial, z) components, oriented +z (analytic)
    nz: float
    steep: bool  # riser/fillet/rim ring: the full radial chord cut counts
    slope: float


def surface_rings(surface: Surface, tol: float) -> list[_Ring]:
    """Rings of one surface from the axis to its semi-aperture (duplicates at sharp corners)."""
    rings: list[_Ring] = []
    for pc in _pieces(surface):
        r = _radii_for_piece(surface, pc, tol)
        h, h1, _ = _piece_eval(surface, pc, r)
        g = 1.0 / np.sqrt(1.0 + h1 * h1)
        steep = pc.kind != "smooth"
        for j in range(len(r)):
            ring = _Ring(float(r[j]), float(surface.z_vertex_mm + h[j]), float(-h1[j] * g[j]), float(g[j]), steep,
                         float(h1[j]))
            if rings and j == 0 and not pc.sharp_start and abs(rings[-1].r - ring.r) < 1e-15:
                continue  # shared ring between tangent-continuous pieces
            rings.append(ring)
    return rings


def _segments_needed(ring: _Ring, tol_az: float) -> int:
    """Smallest multiple of ``_BASE_SEGMENTS`` whose chord cut ``r (1 - cos(pi/M))`` times the ring's lever
    is at most ``tol_az``: ``|h'|`` (vertical error, capped at 1) on a smooth piece, the normal's radial
    component ``|n_r|`` (distance to the profile line / circle) on risers, fillets and the rim."""
    if ring.r <= 0:
        return 1
    lever = abs(ring.nr) if ring.steep else min(1.0, abs(ring.slope))
    if lever * ring.r * 2 <= tol_az:
        return _BASE_SEGMENTS
    # r (1 - cos(pi/M)) * lever <= tol_az
    m = np.pi / np.arccos(max(-1.0, 1.0 - tol_az / (lever * ring.r)))
    return int(_BASE_SEGMENTS * max(1, int(np.ceil(m / _BASE_SEGMENTS - 1e-9))))


@dataclass
class LensMesh:
    """A closed triangle mesh of a lens (mm, float64).

    Attributes
    ----------
    vertices : (V, 3)
    faces : (F, 3) int64, counter-clockwise seen from outside
    normals : (V, 3) analytic unit vertex normals pointing out of the solid
    max_sag_error_mm
        Measured maximum deviation from the analytic surfaces (see the module docstring).
    sag_tolerance_mm
        The requested tolerance.
    """

    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    max_sag_error_mm: float
    sag_tolerance_mm: float
    rings_per_surface: list[int] = field(default_factory=list)
    max_segments: int = 0
    build_time_s: float = 0.0
    lens_name: str = ""

    @property
    def n_triangles(self) -> int:
        return int(len(self.faces))

    @property
    def n_vertices(self) -> int:
        return int(len(self.vertices))

    def summary(self) -> dict:
        return {"triangles": self.n_triangles, "vertices": self.n_vertices,
                "sag_tolerance_mm": self.sag_tolerance_mm, "max_sag_error_mm": self.max_sag_error_mm,
                "rings_per_surface": list(self.rings_per_surface), "max_segments": self.max_segments,
                "build_time_s": self.build_time_s}

    # -- checks ------------------------------------------------------------------------------------
    def welded_faces(self, decimals: int = 9) -> np.ndarray:
        """Faces re-indexed onto unique positions (duplicated sharp-edge vertices merged)."""
        key = np.round(self.vertices, decimals)
        _, inv = np.unique(key, axis=0, return_inverse=True)
        return inv.reshape(-1)[self.faces]

    def check_watertight(self) -> dict:
        """Edge statistics after welding: closed iff every undirected edge is in exactly two faces
        and every directed edge appears once (consistent orientation)."""
        f = self.welded_faces()
        e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
        degenerate = int(np.sum((f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 0] == f[:, 2])))
        und = np.sort(e, axis=1)
        _, counts = np.unique(und, axis=0, return_counts=True)
        _, dcounts = np.unique(e, axis=0, return_counts=True)
        return {"closed": bool(np.all(counts == 2) and degenerate == 0), "edges": int(len(counts)),
                "boundary_edges": int(np.sum(counts == 1)), "nonmanifold_edges": int(np.sum(counts > 2)),
                "oriented": bool(np.all(dcounts == 1)), "degenerate_faces": degenerate}

    def face_normals(self) -> np.ndarray:
        v = self.vertices
        n = np.cross(v[self.faces[:, 1]] - v[self.faces[:, 0]], v[self.faces[:, 2]] - v[self.faces[:, 0]])
        return n / np.linalg.norm(n, axis=1, keepdims=True)

    def signed_volume(self) -> float:
        v = self.vertices[self.faces]
        return float(np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2])).sum() / 6.0)

    # -- export ------------------------------------------------------------------------------------
    def write_ply(self, path) -> "object":
        """Binary little-endian PLY (float32 x y z nx ny nz, int32 faces), written atomically."""
        from simcapture.io import atomic_path

        header = ("ply\nformat binary_little_endian 1.0\n"
                  f"comment simcapture lens {self.lens_name} mm, max sag error {self.max_sag_error_mm:.3g} mm\n"
                  f"element vertex {self.n_vertices}\nproperty float x\nproperty float y\nproperty float z\n"
                  "property float nx\nproperty float ny\nproperty float nz\n"
                  f"element face {self.n_triangles}\nproperty list uchar int vertex_indices\nend_header\n")
        vert = np.hstack([self.vertices, self.normals]).astype("<f4")
        faces = np.empty(self.n_triangles, dtype=[("n", "u1"), ("i", "<i4", (3,))])
        faces["n"] = 3
        faces["i"] = self.faces
        with atomic_path(path) as tmp:
            with open(tmp, "wb") as fh:
                fh.write(header.encode("ascii"))
                fh.write(vert.tobytes())
                fh.write(faces.tobytes())
        return path

    def to_mitsuba(self, name: str = "lens", bsdf=None, props=None):
        """A ``mi.Mesh`` filled through ``mi.traverse`` (no file), keeping the analytic vertex normals.

        A Mitsuba variant must be set. ``bsdf``: a loaded BSDF (e.g.
        ``mi.load_dict({"type": "dielectric", "int_ior": 1.49, "ext_ior": 1.0})``) attached to the mesh.
        Positions, normals and indices are converted to float32 / uint32 here.
        """
        import mitsuba as mi

        if props is None:
            props = mi.Properties()
        if bsdf is not None:
            props["bsdf"] = bsdf
        mesh = mi.Mesh(name, self.n_vertices, self.n_triangles, props=props, has_vertex_normals=True)
        params = mi.traverse(mesh)
        params["vertex_positions"] = mi.Float(np.ascontiguousarray(self.vertices, dtype=np.float32).ravel())
        params["vertex_normals"] = mi.Float(np.ascontiguousarray(self.normals, dtype=np.float32).ravel())
        params["faces"] = mi.UInt32(np.ascontiguousarray(self.faces, dtype=np.uint32).ravel())
        params.update()
        return mesh


@dataclass(frozen=True)
class FlatFace:
    """A flat end face of a lens mesh, as its float32 copy (what Mitsuba traces) has it (:func:`flat_end_face`).

    Every point of the plane ``z = z_mm`` within ``radius_mm`` of the optical axis lies on one of the face's
    triangles, whose vertex (shading) and geometric normals are all exactly ``(0, 0, outward_z)``; every
    vertex of the mesh lies on the inner side (``(z - z_mm) * outward_z <= 0``), so a ray that leaves through
    the face never meets the mesh again. Units mm.
    """

    z_mm: float
    outward_z: float
    radius_mm: float
    triangles: int


def _axis_in_faces(xy: np.ndarray) -> bool:
    """Whether the point (0, 0) lies in (or on) one of the triangles ``xy`` (F, 3, 2)."""
    a, b, c = xy[:, 0], xy[:, 1], xy[:, 2]

    def cross(p, q, o):  # z of (p - o) x (q - o) with the point (0, 0) as q
        return (p[:, 0] - o[:, 0]) * (q[:, 1] - o[:, 1]) - (p[:, 1] - o[:, 1]) * (q[:, 0] - o[:, 0])

    zero = np.zeros_like(a)
    d1, d2, d3 = cross(b, zero, a), cross(c, zero, b), cross(a, zero, c)
    return bool(np.any(((d1 >= 0) & (d2 >= 0) & (d3 >= 0)) | ((d1 <= 0) & (d2 <= 0) & (d3 <= 0))))


def flat_end_face(vertices: np.ndarray, faces: np.ndarray, normals: np.ndarray) -> FlatFace | None:
    """The flat face at the lowest (else the highest) z of a closed lens mesh, or None (:class:`FlatFace`).

    Works on the float32 copy of the buffers (as handed to Mitsuba): a face triangle has its three vertices
    exactly at the extreme z and its vertex normals exactly ``(0, 0, -1)`` (lowest z) or ``(0, 0, +1)``
    (highest z). The covered disc's radius is the distance from the axis to the nearest boundary edge of those
    triangles (edges of one triangle only, after welding coincident positions): for a disc face meshed with
    ``M`` rim segments, the inscribed radius ``r cos(pi / M)`` of its polygon. None when no such face covers the
    axis (a curved or annular end face).
    """
    v = np.asarray(vertices, dtype=np.float32)
    n = np.asarray(normals, dtype=np.float32)
    f = np.asarray(faces, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0 or f.size == 0:
        return None
    for z, s in ((v[:, 2].min(), -1.0), (v[:, 2].max(), 1.0)):
        on = np.all(v[f][:, :, 2] == z, axis=1)
        nf = n[f]
        on &= np.all((nf[:, :, 0] == 0) & (nf[:, :, 1] == 0) & (nf[:, :, 2] == s), axis=1)
        if not on.any():
            continue
        tri = v[f[on]].astype(np.float64)
        gz = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        if np.any(np.sign(gz[:, 2]) != s) or np.any(gz[:, :2] != 0):
            continue
        if not _axis_in_faces(tri[:, :, :2]):
            continue
        _, weld = np.unique(v[f[on]].reshape(-1, 3), axis=0, return_inverse=True)
        w = weld.reshape(-1, 3)
        e = np.sort(np.concatenate([w[:, [0, 1]], w[:, [1, 2]], w[:, [2, 0]]]), axis=1)
        ends = np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]])[:, :, :2]
        _, first, counts = np.unique(e, axis=0, return_index=True, return_counts=True)
        a, b = ends[first[counts == 1], 0], ends[first[counts == 1], 1]
        if len(a) == 0:
            continue
        ab = b - a
        t = np.clip(-np.einsum("ij,ij->i", a, ab) / np.einsum("ij,ij->i", ab, ab), 0.0, 1.0)
        radius = float(np.min(np.hypot(*(a + t[:, None] * ab).T)))
        return FlatFace(float(z), s, radius, int(on.sum()))
    return None


class _Builder:
    def __init__(self):
        self.v: list[np.ndarray] = []
        self.n: list[np.ndarray] = []
        self.f: list[np.ndarray] = []
        self.count = 0

    def ring(self, r, z, nr, nz, m, flip):
        """Add a ring of ``m`` vertices (one if r == 0); normals (nr, nz) flipped if ``flip``."""
        s = -1.0 if flip else 1.0
        if r == 0.0:
            m = 1
        phi = 2 * np.pi * np.arange(m) / m
        c, si = np.cos(phi), np.sin(phi)
        self.v.append(np.column_stack([r * c, r * si, np.full(m, z)]))
        self.n.append(np.column_stack([s * nr * c, s * nr * si, np.full(m, s * nz)]))
        start = self.count
        self.count += m
        return start, m

    def strip(self, inner, outer, flip):
        """Triangles between ring ``inner`` (start, m) and ``outer``; counter-clockwise about +z unless flip.

        The rings' vertex angles ``2 pi k / m`` are merged (exact integer comparison, ties to the inner
        ring): each step advances one ring by one vertex, one triangle each, ``m_inner + m_outer`` in all
        (``2 m`` for equal counts, a fan for a one-vertex centre); every ring edge is in one triangle."""
        (a0, ma), (b0, mb) = inner, outer
        # event k of ring a at angle (k + 1) / ma, of ring b at (l + 1) / mb: compare (k + 1) mb with (l + 1) ma
        # (a one-vertex ring, the axis, has no edge: no events of its own)
        na, nb = (ma if ma > 1 else 0), (mb if mb > 1 else 0)
        keys = np.concatenate([np.arange(1, na + 1) * mb, np.arange(1, nb + 1) * ma])
        is_b = np.concatenate([np.zeros(na, bool), np.ones(nb, bool)])
        order = np.lexsort((is_b, keys))
        b_ev = is_b[order]
        j = np.cumsum(b_ev) - b_ev           # ring-b vertices passed before each event
        i = np.cumsum(~b_ev) - ~b_ev
        ai, bj = a0 + i % ma, b0 + j % mb
        third = np.where(b_ev, b0 + (j + 1) % mb, a0 + (i + 1) % ma)
        tris = np.column_stack([ai, bj, third]).astype(np.int64)
        if flip:
            tris = tris[:, ::-1]
        self.f.append(tris)

    def rim(self, front, back, flip):
        (a0, m), (b0, mb) = front, back
        assert m == mb
        i = np.arange(m)
        fa, fb = a0 + i, a0 + (i + 1) % m
        ba, bb = b0 + i, b0 + (i + 1) % m
        tris = np.vstack([np.column_stack([fa, fb, bb]), np.column_stack([fa, bb, ba])])
        self.f.append(tris[:, ::-1] if flip else tris)


def _measure_error(surface: Surface, rings: list[_Ring], ms: list[int]) -> float:
    """Max deviation of triangle points from the analytic surface, for one surface."""
    worst = 0.0
    pieces = _pieces(surface)
    for j in range(len(rings) - 1):
        a, b = rings[j], rings[j + 1]
        if b.r - a.r <= 0:
            continue
        m = min(ms[j], ms[j + 1]) if min(ms[j], ms[j + 1]) > 1 else max(ms[j], ms[j + 1])
        phi = np.pi / m  # half the coarser ring's azimuthal step: its worst chord midpoint
        # points: radial midpoints on the chord at both rings' angular midpoints, centroids
        t = np.array([0.0, 0.25, 0.5, 0.75, 1.0])
        r_chord = np.concatenate([(a.r + (b.r - a.r) * t) * np.cos(phi),
                                  (a.r + (b.r - a.r) * t)])
        z_chord = np.concatenate([a.z + (b.z - a.z) * t, a.z + (b.z - a.z) * t])
        rm = 0.5 * (a.r + b.r)
        # which piece holds this ring interval
        pc = next((p for p in pieces if p.r_a - 1e-12 <= rm <= p.r_b + 1e-12), pieces[-1])
        if pc.kind == "smooth":
            rr = np.clip(r_chord, pc.r_a, pc.r_b)
            h = _piece_eval(surface, pc, rr)[0]
            err = np.abs(z_chord - (surface.z_vertex_mm + h))
        elif pc.kind == "line":
            pa = np.array([pc.r_a, surface.z_vertex_mm + _piece_eval(surface, pc, np.array([pc.r_a]))[0][0]])
            pb = np.array([pc.r_b, surface.z_vertex_mm + _piece_eval(surface, pc, np.array([pc.r_b]))[0][0]])
            dvec = (pb - pa) / np.linalg.norm(pb - pa)
            rel = np.column_stack([r_chord - pa[0], z_chord - pa[1]])
            err = np.abs(rel[:, 0] * dvec[1] - rel[:, 1] * dvec[0])
        else:
            rc, hc = pc.center
            err = np.abs(np.hypot(r_chord - rc, z_chord - (surface.z_vertex_mm + hc)) - pc.radius)
        worst = max(worst, float(err.max()))
    return worst


def _assign_segments(rings: list[_Ring], tol_az: float, m_outer: int) -> list[int]:
    """Segments per ring: a strip's requirement (the larger of its two rings' needs) on both its rings,
    duplicated (sharp-edge) rings share a count, the outermost ring at least ``m_outer``, neighbours differ
    by at most a factor 2, and two rings closer than the outer one's chord sagitta / ``_MAX_SAGITTA_GAP`` get one count
    unless it doubles outward (their zipper triangles would be slivers or turn over). Counts are only ever
    raised, so every requirement holds."""
    need = [max(_segments_needed(rg, tol_az), _MIN_SEGMENTS) if rg.r > 0 else 1 for rg in rings]
    n = len(need)
    ms = [max(need[max(k - 1, 0):k + 2]) if rings[k].r > 0 else 1 for k in range(n)]
    ms[-1] = max(ms[-1], m_outer)
    for _ in range(n):
        changed = False
        for k in range(n - 1):
            a, b = k, k + 1
            if rings[a].r <= 0:
                continue
            if rings[a].r == rings[b].r and ms[a] != ms[b]:
                ms[a] = ms[b] = max(ms[a], ms[b])
                changed = True
            if (ms[a] != ms[b] and ms[b] != 2 * ms[a] and rings[a].r < rings[b].r
                    and rings[b].r * (1.0 - np.cos(np.pi / ms[b])) > _MAX_SAGITTA_GAP * (rings[b].r - rings[a].r)):
                # an inner vertex between two outer ones (any count but a doubling outward) must lie well
                # inside the outer chord, else its triangle is a sliver or turns over (rings closer than
                # the chord's sagitta / _MAX_SAGITTA_GAP): equal counts keep the vertices aligned
                ms[a] = ms[b] = max(ms[a], ms[b])
                changed = True
            if 2 * ms[a] < ms[b]:
                ms[a] = -(-ms[b] // (2 * _BASE_SEGMENTS)) * _BASE_SEGMENTS
                changed = True
            elif 2 * ms[b] < ms[a]:
                ms[b] = -(-ms[a] // (2 * _BASE_SEGMENTS)) * _BASE_SEGMENTS
                changed = True
        if not changed:
            break
    return [int(m) for m in ms]


def tessellate(lens: Lens, sag_tolerance_mm: float = 1e-4) -> LensMesh:
    """Closed mesh of every solid element of ``lens`` (see the module docstring).

    Raises
    ------
    ValueError
        For ideal/pinhole lenses (no geometry), a tolerance <= 0, or an element whose two surfaces have
        different semi-apertures (the rim would not close).
    """
    t0 = time.perf_counter()
    tol = float(sag_tolerance_mm)
    if not (np.isfinite(tol) and tol > 0):
        raise ValueError(f"sag_tolerance_mm must be > 0, got {sag_tolerance_mm!r}")
    if lens.kind != "refractive":
        raise ValueError(f"lens {lens.name!r} of kind {lens.kind!r} has no geometry to tessellate")
    why = unmeshable_reason(lens)
    if why:
        raise ValueError(why)
    if not lens.elements():
        raise ValueError(f"lens {lens.name!r} has no solid element (no non-air medium between two surfaces)")
    bld = _Builder()
    worst = 0.0
    nrings = []
    max_m = 0
    for i, j in lens.elements():
        front, back = lens.surfaces[i], lens.surfaces[j]
        if abs(front.semi_aperture_mm - back.semi_aperture_mm) > 1e-12:
            raise ValueError(f"lens {lens.name!r}: surfaces {front.name!r} and {back.name!r} have different "
                             f"semi_aperture_mm ({front.semi_aperture_mm}, {back.semi_aperture_mm}): the rim "
                             f"cylinder needs one radius")
        rr = [surface_rings(front, 0.5 * tol), surface_rings(back, 0.5 * tol)]
        r_rim = front.semi_aperture_mm
        rim_m = _segments_needed(_Ring(r_rim, 0, 1, 0, True, 0), 0.5 * tol)
        ms_all = [_assign_segments(rings, 0.5 * tol, rim_m) for rings in rr]
        m_outer = max(ms_all[0][-1], ms_all[1][-1])
        ms_all = [_assign_segments(rings, 0.5 * tol, m_outer) for rings in rr]
        outer_rings = []
        for side, (rings, ms, surf) in enumerate(zip(rr, ms_all, (front, back))):
            flip = side == 0  # front surface: outward normal faces -z
            prev = None
            for k, rg in enumerate(rings):
                cur = bld.ring(rg.r, rg.z, rg.nr, rg.nz, ms[k], flip)
                if prev is not None and not (rg.r == rings[k - 1].r):
                    bld.strip(prev, cur, flip)
                prev = cur
            outer_rings.append((rings[-1], prev))
            worst = max(worst, _measure_error(surf, rings, ms))
            nrings.append(len(rings))
            max_m = max(max_m, max(ms))
        # rim: duplicated edge rings with radial normals
        (rf, _), (rb, _) = outer_rings
        fr = bld.ring(rf.r, rf.z, 1.0, 0.0, m_outer, False)
        br = bld.ring(rb.r, rb.z, 1.0, 0.0, m_outer, False)
        bld.rim(fr, br, False)
        worst = max(worst, r_rim * (1 - np.cos(np.pi / m_outer)))
    v = np.vstack(bld.v)
    n = np.vstack(bld.n)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    f = np.vstack(bld.f)
    return LensMesh(v, f, n, float(worst), tol, nrings, int(max_m), time.perf_counter() - t0, lens.name)


def tessellate_interfaces(lens: Lens, sag_tolerance_mm: float = 1e-4) -> tuple[LensMesh, np.ndarray]:
    """One open surface mesh per interface (every surface of ``lens``), for multi-glass lenses.

    Each surface is tessellated as in :func:`tessellate` (same rings, segments and measured error) from
    the axis to its own semi-aperture, with geometric and shading normals toward **-z**, i.e. toward the
    medium in front of it: Mitsuba's exterior side (``ext_ior`` = the medium before the surface,
    ``int_ior`` = the medium after it), so that the surface's relative index is
    ``Lens.interface_indices()[k] = n_after / n_before`` for light from either side (``mi.fresnel`` takes
    the side from the sign of the cosine). No rim: light beyond a clear aperture is absorbed by
    :func:`edge_annuli` (the scene's absorbing ``stop`` shape).

    Returns the mesh and ``face_interface`` (F,) int32: the surface index of every face (the
    ``lensfollow`` integrator picks each hit's eta with it).
    """
    t0 = time.perf_counter()
    tol = float(sag_tolerance_mm)
    if not (np.isfinite(tol) and tol > 0):
        raise ValueError(f"sag_tolerance_mm must be > 0, got {sag_tolerance_mm!r}")
    why = interface_mesh_reason(lens)
    if why:
        raise ValueError(why)
    bld = _Builder()
    worst, nrings, max_m, ids = 0.0, [], 0, []
    for k, surf in enumerate(lens.surfaces):
        rings = surface_rings(surf, 0.5 * tol)
        ms = _assign_segments(rings, 0.5 * tol, _segments_needed(rings[-1], 0.5 * tol))
        n_before = sum(len(f) for f in bld.f)
        prev = None
        for j, rg in enumerate(rings):
            cur = bld.ring(rg.r, rg.z, rg.nr, rg.nz, ms[j], True)
            if prev is not None and not (rg.r == rings[j - 1].r):
                bld.strip(prev, cur, True)
            prev = cur
        ids.append(np.full(sum(len(f) for f in bld.f) - n_before, k, dtype=np.int32))
        worst = max(worst, _measure_error(surf, rings, ms))
        nrings.append(len(rings))
        max_m = max(max_m, max(ms))
    v = np.vstack(bld.v)
    n = np.vstack(bld.n)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    mesh = LensMesh(v, np.vstack(bld.f), n, float(worst), tol, nrings, int(max_m), time.perf_counter() - t0, lens.name)
    return mesh, np.concatenate(ids)


def edge_annuli(lens: Lens, mesh: LensMesh, outer_radius_mm: float = 100.0):
    """Absorbing flat rings (V, F, N) outside every surface's clear aperture of :func:`tessellate_interfaces`'
    ``mesh``: at the z of the surface's rim, from its outermost mesh ring (the very vertices, so no light
    slips between surface and ring) out to ``outer_radius_mm``. A ray that would meet a surface outside its
    semi-aperture is absorbed there, as the numpy tracer clips it (``trace_rays``: ``clipped``)."""
    Vs, Fs, Ns, off = [], [], [], 0
    for k, surf in enumerate(lens.surfaces):
        R = float(surf.semi_aperture_mm)
        at_rim = np.flatnonzero(np.isclose(np.hypot(mesh.vertices[:, 0], mesh.vertices[:, 1]), R, rtol=0, atol=1e-9)
                                & np.isclose(mesh.vertices[:, 2], float(surf.z(np.array([R]))[0]), rtol=0, atol=1e-9))
        m = len(at_rim)
        if m < 3 or outer_radius_mm <= R:
            continue
        inner = mesh.vertices[at_rim]
        order = np.argsort(np.arctan2(inner[:, 1], inner[:, 0]))
        inner = inner[order]
        # a ring can be duplicated (sharp edge): keep one copy of each position
        keep = np.concatenate([[True], np.any(np.abs(np.diff(inner, axis=0)) > 1e-12, axis=1)])
        inner = inner[keep]
        m = len(inner)
        outer = inner.copy()
        outer[:, :2] *= outer_radius_mm / R
        i = np.arange(m)
        j = (i + 1) % m
        Vs.append(np.vstack([inner, outer]))
        Fs.append(off + np.vstack([np.column_stack([i, m + i, m + j]), np.column_stack([i, m + j, j])]))
        Ns.append(np.tile([0.0, 0.0, -1.0], (2 * m, 1)))
        off += 2 * m
    if not Vs:
        return np.zeros((0, 3)), np.zeros((0, 3), np.uint32), np.zeros((0, 3))
    return np.vstack(Vs), np.vstack(Fs).astype(np.uint32), np.vstack(Ns)


def _no_geometry_reason(lens) -> str | None:
    """Why ``lens`` has no dielectric mesh of any kind: no surfaces (ideal / pinhole), or diffractive ones."""
    if lens.kind != "refractive":
        return f"lens {lens.name!r} of kind {lens.kind!r} has no geometry to tessellate"
    diff = [s.name for s in lens.surfaces if hasattr(s.geometry, "kick")]
    if diff:
        return (f"lens {lens.name!r}: surface(s) {diff} are diffractive (a ~1 um relief that diffracts); "
                f"a dielectric mesh cannot represent them: use the numpy tracer / PSF path")
    return None


def interface_mesh_reason(lens) -> str | None:
    """Why ``lens`` has no per-interface mesh (:func:`tessellate_interfaces`; None when it has one)."""
    why = _no_geometry_reason(lens)
    if why:
        return why
    folded = [s.name for s in lens.surfaces if hasattr(s.geometry, "pieces")]
    if folded:
        return (f"lens {lens.name!r}: folded surface(s) {folded} need their risers as closed solid geometry "
                f"(tessellate), not open interfaces")
    return None


def unmeshable_reason(lens) -> str | None:
    """Why ``lens`` cannot become the Mitsuba lens mesh (None when it can).

    The scene gives the lens mesh one dielectric BSDF, i.e. one relative index (``Lens.relative_index``):
    diffractive surfaces, cemented interfaces (glass on both sides) and elements of different glasses
    are refused with a message that names the lens and the surfaces.
    """
    why = _no_geometry_reason(lens)
    if why:
        return why
    air = [s.material_after.name.lower().startswith("air") for s in lens.surfaces]
    cemented = [s.name for s, a, b in zip(lens.surfaces[1:], air[:-1], air[1:]) if not a and not b]
    glasses = sorted({lens.surfaces[i].material_after.name for i, _ in lens.elements()})
    if cemented or len(glasses) > 1:
        return (f"lens {lens.name!r}: cemented surface(s) {cemented} / glasses {glasses}: the Mitsuba lens mesh has "
                f"one dielectric BSDF (one relative index), so a multi-glass lens has no closed-solid mesh; the "
                f"renderer meshes it per interface (tessellate_interfaces, integrator lensfollow)")
    return None


def stop_annulus(z_mm: float, inner_radius_mm: float, outer_radius_mm: float = 100.0, segments: int = 256):
    """Vertices (V,3), faces (F,3), normals (V,3) of a flat ring in the plane z (an aperture stop).

    The inner polygon circumscribes the hole's circle (vertices at r / cos(pi/N)), so the opening is
    never smaller than the stop.
    """
    a = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    r_in = inner_radius_mm / math.cos(math.pi / segments)
    inner = np.column_stack([r_in * np.cos(a), r_in * np.sin(a), np.full(segments, z_mm)])
    outer = np.column_stack([outer_radius_mm * np.cos(a), outer_radius_mm * np.sin(a), np.full(segments, z_mm)])
    V = np.vstack([inner, outer])
    i = np.arange(segments)
    j = (i + 1) % segments
    F = np.vstack([np.column_stack([i, segments + i, segments + j]), np.column_stack([i, segments + j, j])])
    N = np.tile([0.0, 0.0, -1.0], (len(V), 1))
    return V, F.astype(np.uint32), N
