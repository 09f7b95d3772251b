"""Minimal ISP: black subtraction, normalisation, white balance, demosaic, colour matrix, sRGB preview.

Steps of :func:`run_isp` (raw DN ``(H, W)`` -> linear RGB ``(H, W, 3)``):

1. ``x = (raw − black) / (white − black)`` (:func:`normalise_raw`): 1.0 is the raw clip level; negative
   values from read noise are kept (clip only for previews), so that averages stay unbiased.
2. White balance: per-CFA-colour gains (G = 1) applied to the mosaic. Default ``"display"``: the gains that
   make the LCD's white neutral, computed from the display's and camera's spectra
   (:func:`display_white_balance`) — the known calibration white of the lab, independent of image content,
   so every capture of a data set is balanced alike. ``"gray_world"`` (:func:`gray_world_white_balance`,
   the mosaic's channel means made equal) and ``"none"`` are options.
3. Demosaic with colour-demosaicing: ``"malvar2004"`` (Malvar, He & Cutler 2004, default), ``"menon2007"``
   (DDFAPD), ``"bilinear"``.
4. Colour matrix: a 3x3 ``M`` from white-balanced camera RGB to linear sRGB (IEC 61966-2-1 primaries,
   D65; ``output="adobe_rgb_linear"``: Adobe RGB (1998) primaries, D65, as the paper's pairs), least-squares fitted (:func:`fit_colour_matrix`) on the camera's responses to the display's
   primaries, white and greys against their CIE 1931 XYZ -> sRGB values (:func:`display_colour_matrix`).
   The camera response to a displayed colour is linear in the display's linear drive, ``cam = C·rgb`` and
   ``XYZ = X·rgb``, so over everything the display can show the fit is exact: ``M ∝ M_sRGB · X · C⁻¹``
   (no metamerism error; objects with other spectra, e.g. the 3-D scene, would need a broader training set).
   ``M`` is scaled so that the display white maps to equal sRGB values (``M·1 = 1`` for a D65 white).
   A narrow-band or monochrome capture (fewer than three independent band responses, e.g.
   ``bands=520:580:2``) has no such matrix: :func:`process_raw` then skips step 4 with a
   :class:`ColourMatrixWarning`, and its output is white-balanced camera RGB (``info["output"]``).

:func:`srgb_encode` makes previews (clip to [0, 1], inverse sRGB EOTF).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from simcapture.spectral import Bands

from .bayer import cfa_masks, channel_means, validate_pattern
from .sensor import SensorConfig, expected_electrons

__all__ = [
    "IspConfig",
    "DEMOSAIC_METHODS",
    "WHITE_BALANCE_METHODS",
    "normalise_raw",
    "gray_world_white_balance",
    "display_camera_response",
    "display_white_balance",
    "apply_white_balance",
    "demosaic",
    "fit_colour_matrix",
    "DegenerateColoursError",
    "ColourMatrixWarning",
    "display_colour_matrix",
    "display_colour_matrix_or_none",
    "apply_colour_matrix",
    "run_isp",
    "process_raw",
    "srgb_encode",
    "srgb_preview",
    "ISP_STRIP_ROWS",
    "ISP_HALO_ROWS",
    "XYZ_TO_SRGB",
    "OUTPUT_COLOURSPACES",
    "ISP_OUTPUTS",
    "xyz_to_rgb_matrix",
]

DEMOSAIC_METHODS = ("malvar2004", "menon2007", "bilinear")
WHITE_BALANCE_METHODS = ("display", "gray_world", "none")

#: CIE XYZ -> linear sRGB (IEC 61966-2-1, D65), from colour-science's sRGB colourspace.
XYZ_TO_SRGB = np.array([[3.2406, -1.5372, -0.4986], [-0.9689, 1.8758, 0.0415], [0.0557, -0.2040, 1.0570]])

#: ISP outputs with a colour matrix -> colour-science RGB colourspace of the target (both D65)
OUTPUT_COLOURSPACES = {"srgb_linear": "sRGB", "adobe_rgb_linear": "Adobe RGB (1998)"}
ISP_OUTPUTS = ("srgb_linear", "adobe_rgb_linear", "camera")


def xyz_to_rgb_matrix(output: str) -> np.ndarray:
    """CIE XYZ -> linear RGB of an ISP output space (:data:`OUTPUT_COLOURSPACES`); sRGB keeps
    :data:`XYZ_TO_SRGB` (IEC 61966-2-1's rounded matrix), others come from colour-science."""
    if output == "srgb_linear":
        return XYZ_TO_SRGB
    if output not in OUTPUT_COLOURSPACES:
        raise ValueError(f"xyz_to_rgb_matrix: output {output!r} not one of {sorted(OUTPUT_COLOURSPACES)}")
    import colour

    return np.asarray(colour.RGB_COLOURSPACES[OUTPUT_COLOURSPACES[output]].matrix_XYZ_to_RGB, float)


@dataclass(frozen=True)
class IspConfig:
    """ISP choices (see module docstring). ``output``: ``"srgb_linear"`` or ``"adobe_rgb_linear"`` (colour
    matrix to that space applied) or ``"camera"`` (white-balanced camera RGB, no matrix)."""

    white_balance: str = "display"
    demosaic: str = "malvar2004"
    output: str = "srgb_linear"

    def __post_init__(self):
        if self.white_balance not in WHITE_BALANCE_METHODS:
            raise ValueError(f"IspConfig.white_balance: {self.white_balance!r} not one of {WHITE_BALANCE_METHODS}")
        if self.demosaic not in DEMOSAIC_METHODS:
            raise ValueError(f"IspConfig.demosaic: {self.demosaic!r} not one of {DEMOSAIC_METHODS}")
        if self.output not in ISP_OUTPUTS:
            raise ValueError(f"IspConfig.output: {self.output!r} not one of {ISP_OUTPUTS}")


def normalise_raw(raw_dn, black_level_dn: float, white_level_dn: float, *, clip: bool = False) -> np.ndarray:
    """``(raw − black) / (white − black)`` as float64; ``clip`` to [0, 1] optionally."""
    r = np.asarray(raw_dn, dtype=np.float64)
    if not white_level_dn > black_level_dn:
        raise ValueError(f"normalise_raw: white_level_dn ({white_level_dn}) must exceed black_level_dn ({black_level_dn})")
    x = (r - black_level_dn) / (white_level_dn - black_level_dn)
    return np.clip(x, 0.0, 1.0) if clip else x


def gray_world_white_balance(cfa, pattern: str = "RGGB") -> np.ndarray:
    """Gains ``(3,)`` (G = 1) that equalise the mosaic's R, G, B means (gray-world assumption)."""
    m = channel_means(cfa, pattern)
    if not np.all(m > 0):
        raise ValueError(f"gray_world_white_balance: channel means must be > 0, got {m.tolist()} (black image?)")
    return m[1] / m


def display_camera_response(bands: Bands, lcd, sensor: SensorConfig, *, qe=None) -> tuple[np.ndarray, np.ndarray]:
    """Mean photo-electrons per unit radiance drive, in the band model the sensor uses.

    Returns ``(C, c_black)``: ``C[k, c]`` electrons in camera channel k per unit linear drive of primary c,
    and ``c_black[k]`` for the black level, for a unit-étendue pixel (radiance × 1 sr·m² → irradiance
    1 W/m²/nm per W/sr/m²/nm). Only ratios are used (white balance, colour matrix), so the étendue cancels.
    """
    from simcapture.display import black_band_radiance, primaries_band_radiance

    P = primaries_band_radiance(bands, lcd)  # (B, 3)
    k = black_band_radiance(bands, lcd)  # (B,)
    cols = []
    for L in (P[:, 0], P[:, 1], P[:, 2], k):
        E = np.broadcast_to(L[:, None, None], (len(bands), 2, 2))
        e = expected_electrons(E, bands, sensor, qe=qe)  # a 2x2 tile holds every CFA colour
        m = cfa_masks((2, 2), sensor.cfa_pattern)
        cols.append(np.array([e[m[j]].mean() for j in range(3)]))
    C = np.stack(cols[:3], axis=1)
    return C, cols[3]


def display_white_balance(bands: Bands, lcd, sensor: SensorConfig, *, qe=None) -> np.ndarray:
    """Gains ``(3,)`` (G = 1) that make the display white (code 1, 1, 1) neutral in camera RGB."""
    C, c0 = display_camera_response(bands, lcd, sensor, qe=qe)
    white = C.sum(axis=1) + c0
    if not np.all(white > 0):
        raise ValueError(f"display_white_balance: camera response to the display white {white.tolist()} has a zero channel")
    return white[1] / white


def apply_white_balance(cfa, gains, pattern: str = "RGGB") -> np.ndarray:
    """Multiply each CFA colour of a mosaic by its gain (float64 copy)."""
    a = np.asarray(cfa, dtype=np.float64)
    g = np.asarray(gains, dtype=np.float64)
    if g.shape != (3,) or not np.all(np.isfinite(g)) or np.any(g <= 0):
        raise ValueError(f"apply_white_balance: gains must be 3 finite positive numbers, got {g.tolist()}")
    m = cfa_masks(a.shape, pattern)
    out = a.copy()
    for k in range(3):
        out[m[k]] *= g[k]
    return out


def demosaic(cfa, pattern: str = "RGGB", method: str = "malvar2004") -> np.ndarray:
    """Full RGB ``(H, W, 3)`` float64 from a mosaic, with colour-demosaicing."""
    import colour_demosaicing as cd

    p = validate_pattern(pattern)
    a = np.asarray(cfa, dtype=np.float64)
    if a.ndim != 2 or min(a.shape) < 2:
        raise ValueError(f"demosaic: expected an (H, W) mosaic with H, W >= 2, got shape {a.shape}")
    funcs = {"malvar2004": cd.demosaicing_CFA_Bayer_Malvar2004, "menon2007": cd.demosaicing_CFA_Bayer_Menon2007,
             "bilinear": cd.demosaicing_CFA_Bayer_bilinear}
    if method not in funcs:
        raise ValueError(f"demosaic: method {method!r} not one of {DEMOSAIC_METHODS}")
    # colour-demosaicing convolves with scipy's "reflect" border (edge pixel repeated), which swaps the CFA
    # phase beyond the border and corrupts the outermost pixels. Padding by an even width with numpy's
    # "reflect" (edge not repeated: index -k -> k) keeps every pixel's CFA colour; the pad is cropped off.
    pad = 4
    ap = np.pad(a, pad, mode="reflect") if min(a.shape) > pad else np.pad(a, pad, mode="wrap")
    out = np.asarray(funcs[method](ap, p), dtype=np.float64)
    return out[pad:-pad, pad:-pad]


class DegenerateColoursError(ValueError):
    """The training colours span fewer than three dimensions: no 3x3 colour matrix can be fitted."""


class ColourMatrixWarning(RuntimeWarning):
    """The colour matrix was skipped (a narrow-band or monochrome capture)."""


def fit_colour_matrix(camera_rgb, target_rgb) -> np.ndarray:
    """Least-squares 3x3 ``M`` with ``target ≈ camera @ M.T`` over N >= 3 training colours ``(N, 3)``."""
    A = np.asarray(camera_rgb, dtype=np.float64)
    T = np.asarray(target_rgb, dtype=np.float64)
    if A.ndim != 2 or A.shape[1] != 3 or A.shape != T.shape or A.shape[0] < 3:
        raise ValueError(f"fit_colour_matrix: need camera and target of one shape (N >= 3, 3), got {A.shape}, {T.shape}")
    M_T, _, rank, _ = np.linalg.lstsq(A, T, rcond=None)
    if rank < 3:
        raise DegenerateColoursError(f"fit_colour_matrix: training colours are degenerate (rank {rank} < 3)")
    return M_T.T


def display_colour_matrix(bands: Bands, lcd, sensor: SensorConfig, *, wb_gains=None, qe=None,
                          output: str = "srgb_linear") -> np.ndarray:
    """Colour matrix white-balanced camera RGB -> linear sRGB (or ``output``'s space: ``"adobe_rgb_linear"``),
    fitted over the display (module docstring).

    Training colours: the three primaries at full drive, the white, and greys 0.25, 0.5 (black level
    included in each). ``M`` is scaled so that the display white maps to sRGB values equal to its
    white-balanced green response (``M @ 1 = 1`` when the display white is D65).
    """
    from simcapture.display import display_spectra, integrate_against_cmfs

    C, c0 = display_camera_response(bands, lcd, sensor, qe=qe)
    g = display_white_balance(bands, lcd, sensor, qe=qe) if wb_gains is None else np.asarray(wb_gains, float)
    s = display_spectra(lcd)
    X = integrate_against_cmfs((s.wavelength_nm, s.primaries), (0, 1, 2)).T  # (XYZ, primary)
    x0 = integrate_against_cmfs((s.wavelength_nm, s.black), (0, 1, 2))[0]
    drives = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1], [0.25, 0.25, 0.25], [0.5, 0.5, 0.5]], float)
    cam = (drives @ C.T + c0) * g
    xyz = drives @ X.T + x0
    white_cam_g = (C.sum(axis=1) + c0)[1] * g[1]
    white_Y = (X.sum(axis=1) + x0)[1]
    target = xyz @ xyz_to_rgb_matrix(output).T * (white_cam_g / white_Y)
    return fit_colour_matrix(cam, target)


def apply_colour_matrix(rgb, M, *, out: np.ndarray | None = None, strip_rows: int | None = None) -> np.ndarray:
    """``rgb @ M.T`` for an ``(..., 3)`` image (float64).

    ``out``: an ``(H, W, 3)`` array (e.g. float32, may be ``rgb`` itself) filled strip by strip of
    ``strip_rows`` rows (default :data:`ISP_STRIP_ROWS`), so that no float64 copy of the whole image is made.
    """
    M = np.asarray(M, dtype=np.float64)
    if M.shape != (3, 3):
        raise ValueError(f"apply_colour_matrix: M must be 3x3, got {M.shape}")
    if out is None:
        return np.asarray(rgb, dtype=np.float64) @ M.T
    if out.shape != np.shape(rgb) or out.ndim != 3:
        raise ValueError(f"apply_colour_matrix: out must be (H, W, 3) of rgb's shape {np.shape(rgb)}, got {out.shape}")
    step = _isp_step(strip_rows, out.shape[0])
    for r0 in range(0, out.shape[0], step):
        out[r0:r0 + step] = np.asarray(rgb[r0:r0 + step], dtype=np.float64) @ M.T
    return out


#: rows per strip of :func:`run_isp` and the strip-wise helpers (a strip's float64 temporaries: ~100 B per pixel)
ISP_STRIP_ROWS = 256
#: rows of context above and below each ISP strip: more than any demosaicing kernel's reach (Malvar 2004: 2,
#: Menon 2007: <= 8), so that each strip's own rows equal the whole-image result (tested for every method)
ISP_HALO_ROWS = 16


def _isp_step(strip_rows, h: int) -> int:
    if strip_rows is None:
        return ISP_STRIP_ROWS
    if not (isinstance(strip_rows, (int, np.integer)) and strip_rows >= 1):
        raise ValueError(f"strip_rows must be an integer >= 1 or None, got {strip_rows!r}")
    return int(strip_rows)


def run_isp(raw_dn, sensor: SensorConfig, *, wb_gains=None, colour_matrix=None, demosaic_method: str = "malvar2004",
            origin_px: tuple[int, int] = (0, 0), strip_rows: int | None = None) -> np.ndarray:
    """Raw DN ``(H, W)`` -> linear RGB ``(H, W, 3)`` float32 (1.0 = raw white level before white balance).

    ``wb_gains`` None: gray-world on this raw. ``colour_matrix`` None: camera RGB out (no matrix).
    Computed by strips of ``strip_rows`` rows (default :data:`ISP_STRIP_ROWS`), each demosaiced with
    :data:`ISP_HALO_ROWS` rows of context: the float64 work arrays are a strip's, the result is the
    whole-image one (``strip_rows >= H``).
    """
    from .bayer import pattern_at

    raw = np.asarray(raw_dn)
    if raw.ndim != 2:
        raise ValueError(f"run_isp: raw must be (H, W), got shape {raw.shape}")
    pattern = pattern_at(sensor.cfa_pattern, *origin_px)
    if wb_gains is None:
        g = gray_world_white_balance(normalise_raw(raw, sensor.black_level_dn, sensor.white_level_dn), pattern)
    else:
        g = wb_gains
    H = raw.shape[0]
    step = _isp_step(strip_rows, H)
    out = np.empty(raw.shape + (3,), np.float32)
    for r0 in range(0, H, step):
        r1 = min(H, r0 + step)
        a0, a1 = max(0, r0 - ISP_HALO_ROWS), min(H, r1 + ISP_HALO_ROWS)
        p = pattern_at(pattern, a0, 0)
        x = normalise_raw(raw[a0:a1], sensor.black_level_dn, sensor.white_level_dn)
        rgb = demosaic(apply_white_balance(x, g, p), p, demosaic_method)[r0 - a0:r1 - a0]
        if colour_matrix is not None:
            rgb = apply_colour_matrix(rgb, colour_matrix)
        out[r0:r1] = rgb
    return out


def display_colour_matrix_or_none(bands: Bands, lcd, sensor: SensorConfig, *, wb_gains=None,
                                  qe=None, output: str = "srgb_linear") -> tuple[np.ndarray | None, str | None]:
    """:func:`display_colour_matrix`, or ``(None, reason)`` when ``bands`` cannot tell three colours apart."""
    try:
        return display_colour_matrix(bands, lcd, sensor, wb_gains=wb_gains, qe=qe, output=output), None
    except DegenerateColoursError as exc:
        return None, (f"{len(bands)} band(s) {bands.center_nm.round(1).tolist()} nm give the camera fewer than "
                      f"three independent colours ({exc}): no colour matrix, output is white-balanced camera RGB")


def process_raw(raw_dn, sensor: SensorConfig, isp: IspConfig = IspConfig(), *, bands: Bands | None = None,
                lcd=None, qe=None, origin_px: tuple[int, int] = (0, 0)) -> tuple[np.ndarray, dict]:
    """:func:`run_isp` with the choices of ``isp``; ``bands`` and ``lcd`` are needed for the display-based
    white balance and colour matrix. Returns ``(rgb (H, W, 3) float32, info)`` with the gains and matrix used.
    """
    if (isp.white_balance == "display" or isp.output in OUTPUT_COLOURSPACES) and (bands is None or lcd is None):
        raise ValueError(f"process_raw: white_balance='display' and output={isp.output!r} need bands= and lcd= "
                         "(the display the camera looks at)")
    if isp.white_balance == "display":
        g = display_white_balance(bands, lcd, sensor, qe=qe)
    elif isp.white_balance == "gray_world":
        from .bayer import pattern_at

        g = gray_world_white_balance(normalise_raw(raw_dn, sensor.black_level_dn, sensor.white_level_dn),
                                     pattern_at(sensor.cfa_pattern, *origin_px))
    else:
        g = np.ones(3)
    M, skipped, output = None, None, isp.output
    if isp.output in OUTPUT_COLOURSPACES:
        M, skipped = display_colour_matrix_or_none(bands, lcd, sensor, wb_gains=g, qe=qe, output=isp.output)
        if skipped:
            import warnings

            warnings.warn(f"colour matrix skipped: {skipped}", ColourMatrixWarning, stacklevel=2)
            output = "camera_rgb"
    rgb = run_isp(raw_dn, sensor, wb_gains=g, colour_matrix=M, demosaic_method=isp.demosaic, origin_px=origin_px)
    info = {"white_balance": isp.white_balance, "wb_gains": np.asarray(g).tolist(), "demosaic": isp.demosaic,
            "output": output, "colour_matrix": None if M is None else M.tolist()}
    if skipped:
        info["colour_matrix_skipped"] = skipped
    return rgb, info


def srgb_preview(linear, scale: float = 1.0, *, strip_rows: int | None = None) -> np.ndarray:
    """8-bit sRGB preview ``(H, W, 3)`` uint8 of ``linear * scale``, strip by strip (:func:`srgb_encode` then
    :func:`simcapture.io.to_uint8`: the same bytes as ``write_png(srgb_encode(linear * scale))``).

    Where ``linear * scale`` is float32 (a float32 image, a Python float scale) the bytes come from the exact
    float32 decision table of :func:`_srgb_u8_table` (a lookup and one comparison per value, ~4x faster than
    the float64 encoding); other dtypes are encoded as written."""
    from simcapture.io import to_uint8

    a = np.asarray(linear)
    out = np.empty(a.shape, np.uint8)
    step = _isp_step(strip_rows, a.shape[0])
    for r0 in range(0, a.shape[0], step):
        x = a[r0:r0 + step] * scale
        out[r0:r0 + step] = _srgb_u8_float32(x) if x.dtype == np.float32 else to_uint8(srgb_encode(x))
    return out


#: float32 bits dropped to index :func:`_srgb_u8_table`'s buckets (2^15 values each: 8 mantissa bits kept)
_U8_BUCKET_SHIFT = 15


@functools.lru_cache(maxsize=1)
def _srgb_u8_table() -> tuple[np.ndarray, np.ndarray]:
    """The exact float32 form of ``to_uint8(srgb_encode(v))``: per bucket of float32 values in [0, 1] (the bits
    ``>> _U8_BUCKET_SHIFT``) the byte of its first value ``base`` and the smallest float32 ``thr`` that takes the
    next byte (+inf when none does in the bucket), so ``byte(v) = base[i] + (v >= thr[i])``.

    The thresholds are found by bisection on the float32 bit patterns (ordered like the values for v >= 0) of
    the encoding itself, which is non-decreasing; the table checks that no bucket spans two of them (the
    sRGB curve's steps are >= 0.9 % apart in linear light, a bucket <= 0.8 % wide)."""
    from simcapture.io import to_uint8

    def byte(bits):
        return to_uint8(srgb_encode(np.asarray(bits, np.uint32).view(np.float32))).astype(np.int64)

    one = int(np.float32(1.0).view(np.uint32))
    k = np.arange(1, 256)
    lo, hi = np.zeros(255, np.int64), np.full(255, one, np.int64)       # byte(hi) >= k; find the least such bits
    while np.any(lo < hi):
        mid = (lo + hi) // 2
        ok = byte(mid) >= k
        hi, lo = np.where(ok, mid, hi), np.where(ok, lo, mid + 1)
    first = np.arange((one >> _U8_BUCKET_SHIFT) + 1, dtype=np.int64) << _U8_BUCKET_SHIFT
    base = byte(first)
    last = np.minimum(first + (1 << _U8_BUCKET_SHIFT) - 1, one)
    if np.any(byte(last) - base > 1):
        raise AssertionError("_srgb_u8_table: a bucket spans two sRGB byte steps")
    thr_bits = np.where(base < 255, hi[np.minimum(base, 254)], 0)
    thr = np.where(base < 255, thr_bits.astype(np.uint32).view(np.float32), np.float32(np.inf)).astype(np.float32)
    return base.astype(np.uint8), thr


def _srgb_u8_float32(x: np.ndarray) -> np.ndarray:
    """``to_uint8(srgb_encode(x))`` of a float32 array, by :func:`_srgb_u8_table` (bit-identical)."""
    base, thr = _srgb_u8_table()
    v = np.nan_to_num(np.array(x, np.float32), copy=False, nan=0.0, posinf=1.0, neginf=0.0)
    np.clip(v, 0.0, 1.0, out=v)
    v += np.float32(0.0)                                   # -0.0 -> +0.0 (its sign bit would index past the table)
    i = v.view(np.uint32) >> _U8_BUCKET_SHIFT
    out = base[i]
    out += v >= thr[i]
    return out


def srgb_encode(linear) -> np.ndarray:
    """sRGB-encoded preview in [0, 1] (clip, then the inverse sRGB EOTF of IEC 61966-2-1)."""
    from simcapture.display.transfer import eotf_inverse_sRGB

    a = np.nan_to_num(np.asarray(linear, dtype=np.float64), nan=0.0, posinf=1.0, neginf=0.0)
    return eotf_inverse_sRGB(np.clip(a, 0.0, 1.0))
