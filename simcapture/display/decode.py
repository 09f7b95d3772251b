"""Decode an image file into display code values.

Formats and readers:

=====================  ===================================  ==========================================
extension              reader                               sample types
=====================  ===================================  ==========================================
.png                   imagecodecs (libpng)                 8- and 16-bit; grey, grey+alpha, RGB, RGBA,
                                                            palette (expanded)
.jpg .jpeg             imageio (Pillow, converted to RGB)   8-bit grey / RGB / CMYK
.tif .tiff             tifffile (first page)                8-, 16-bit integer, float32/64; grey, RGB(A),
                                                            palette (CMYK/Lab refused)
.exr                   :func:`simcapture.io.read_exr`       float (taken as *linear* light, see below)
=====================  ===================================  ==========================================

(Pillow reduces 16-bit RGB PNGs to 8 bits, hence libpng through imagecodecs for PNG.) JPEG EXIF orientation
is applied. Embedded ICC profiles and PNG gamma chunks are ignored: code values are shown as they are, as the
PA32UC in its sRGB mode shows an sRGB-encoded file.

Code values are scaled to [0, 1] by the type's full range (``/255``, ``/65535``); float TIFFs are taken
as code values in [0, 1]. EXR files hold scene/linear-light values: they are returned with
``is_linear=True`` and :func:`simcapture.display.lcd.load_display_image` converts them to code values
through the inverse EOTF (values above 1 cannot be shown by the panel and are clipped).

Channel layouts: ``(H, W)`` grey and ``(H, W, 1)`` are replicated to RGB; ``(H, W, 2)`` is grey +
alpha; ``(H, W, 3)`` RGB; ``(H, W, 4)`` RGBA. EXR channels ``R, G, B`` (+ ``A``) or a single ``Y``.

Alpha policy: an LCD has no transparency. The image is **composited over black in linear light**
(the covered fraction α of each pixel shows the colour, the rest shows the panel's black), done by
:func:`simcapture.display.lcd.load_display_image` which knows the EOTF. :func:`decode_image` returns
the alpha plane separately.

Errors name the file: :class:`ImageNotFoundError` (missing), :class:`UnsupportedImageError`
(extension, dtype or channel layout not handled), :class:`CorruptImageError` (reader failed).
All derive from :class:`ImageFileError`, a ``ValueError``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = [
    "ImageFileError",
    "ImageNotFoundError",
    "UnsupportedImageError",
    "CorruptImageError",
    "DecodedImage",
    "SUPPORTED_EXTENSIONS",
    "decode_image",
    "decode_array",
]

SUPPORTED_EXTENSIONS = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".exr")


class ImageFileError(ValueError):
    """An input image that cannot be used; the message names the file."""


class ImageNotFoundError(ImageFileError, FileNotFoundError):
    """The image file does not exist (also a ``FileNotFoundError``)."""


class UnsupportedImageError(ImageFileError):
    """Extension, sample type or channel layout that the decoder does not handle."""


class CorruptImageError(ImageFileError):
    """The file exists but its reader failed (truncated, not the format its name says, ...)."""


@dataclass(frozen=True, eq=False)
class DecodedImage:
    """A decoded image before display processing.

    Attributes
    ----------
    rgb : ndarray (H, W, 3) float64
        Code values in [0, 1] (``is_linear=False``) or linear light (``is_linear=True``, EXR).
    alpha : ndarray (H, W) float64 or None
        Coverage in [0, 1] if the file had an alpha channel.
    is_linear : bool
    bit_depth : int or None
        Bits per sample of integer files (8/16), None for float data.
    source : str
        File path or ``"<array>"``.
    """

    rgb: np.ndarray
    alpha: np.ndarray | None
    is_linear: bool
    bit_depth: int | None
    source: str


def _split_channels(arr: np.ndarray, src: str) -> tuple[np.ndarray, np.ndarray | None]:
    if arr.ndim == 2:
        return np.repeat(arr[..., None], 3, axis=2), None
    if arr.ndim != 3:
        raise UnsupportedImageError(f"image {src!r}: expected (H, W) or (H, W, C) samples, got shape {arr.shape}")
    c = arr.shape[2]
    if c == 1:
        return np.repeat(arr, 3, axis=2), None
    if c == 2:
        return np.repeat(arr[..., :1], 3, axis=2), arr[..., 1]
    if c == 3:
        return arr, None
    if c == 4:
        return arr[..., :3], arr[..., 3]
    raise UnsupportedImageError(f"image {src!r}: {c} channels; expected 1 (grey), 2 (grey+alpha), 3 (RGB) or 4 (RGBA)")


def _to_unit(arr: np.ndarray, src: str) -> tuple[np.ndarray, int | None]:
    if arr.dtype == np.uint8:
        return arr.astype(np.float64) / 255.0, 8
    if arr.dtype == np.uint16:
        return arr.astype(np.float64) / 65535.0, 16
    if arr.dtype == np.bool_:
        return arr.astype(np.float64), 1
    if arr.dtype.kind == "f":
        a = arr.astype(np.float64)
        if not np.all(np.isfinite(a)):
            raise UnsupportedImageError(f"image {src!r}: float samples contain NaN or inf")
        return a, None
    raise UnsupportedImageError(f"image {src!r}: sample type {arr.dtype} not supported "
                                "(expected uint8, uint16 or float)")


def decode_array(arr, *, source: str = "<array>", is_linear: bool = False) -> DecodedImage:
    """Wrap an in-memory image (same layouts and sample types as files) as a :class:`DecodedImage`.

    Float arrays are taken as code values (``is_linear=False``) that must lie in [0, 1].
    """
    arr = np.asarray(arr)
    if arr.size == 0 or arr.ndim < 2 or arr.shape[0] == 0 or arr.shape[1] == 0:
        raise UnsupportedImageError(f"image {source!r}: empty image of shape {arr.shape}")
    unit, depth = _to_unit(arr, source)
    rgb, alpha = _split_channels(unit, source)
    if not is_linear and (rgb.min() < 0.0 or rgb.max() > 1.0):
        raise UnsupportedImageError(f"image {source!r}: code values must lie in [0, 1], got "
                                    f"[{rgb.min():.4g}, {rgb.max():.4g}] (pass uint8/uint16, or floats in [0, 1])")
    if is_linear and rgb.min() < 0.0:
        raise UnsupportedImageError(f"image {source!r}: linear values must be >= 0, got minimum {rgb.min():.4g}")
    if alpha is not None:
        if alpha.min() < 0.0 or alpha.max() > 1.0:
            raise UnsupportedImageError(f"image {source!r}: alpha must lie in [0, 1], got "
                                        f"[{alpha.min():.4g}, {alpha.max():.4g}]")
    return DecodedImage(np.ascontiguousarray(rgb), None if alpha is None else np.ascontiguousarray(alpha),
                        bool(is_linear), depth, source)


def _read_exr_array(path: Path) -> np.ndarray:
    from simcapture.io import read_exr

    try:
        ch = read_exr(path)
    except ValueError as exc:
        raise CorruptImageError(str(exc)) from None
    if "RGB" in ch:
        arr = ch["RGB"]
        if "A" in ch:
            arr = np.concatenate([arr, ch["A"][..., None]], axis=2)
        return arr
    if "Y" in ch:
        arr = ch["Y"]
        return np.stack([arr, ch["A"]], axis=2) if "A" in ch else arr
    raise UnsupportedImageError(f"EXR file {str(path)!r}: channels {sorted(ch)}; expected R,G,B[,A] or Y[,A]")


def _read_tiff(path: Path) -> np.ndarray:
    """First page of a TIFF with tifffile: grey (min-is-black/white), RGB (+alpha), palette."""
    import tifffile

    with tifffile.TiffFile(path) as tf:
        page = tf.pages[0]
        arr = page.asarray()
        kind = page.photometric.name
        if kind == "MINISWHITE":
            arr = (~arr) if arr.dtype.kind in "ub" else 1.0 - arr
        elif kind == "PALETTE":
            cmap = np.asarray(page.colormap)  # (3, 2^bits) uint16
            if cmap.max() < 256:  # 8-bit values stored unscaled
                cmap = cmap.astype(np.uint8)
            elif np.all(cmap % 256 == 0):  # 8-bit values stored as v·256 (Pillow, many writers)
                cmap = (cmap // 256).astype(np.uint8)
            arr = np.moveaxis(cmap[:, arr], 0, -1)
        elif kind not in ("MINISBLACK", "RGB"):
            raise UnsupportedImageError(f"image file {str(path)!r}: TIFF photometric {kind} not supported "
                                        "(expected grey, RGB, RGBA or palette)")
    return arr


def decode_image(path: str | os.PathLike) -> DecodedImage:
    """Read an image file (see the module table) into code values or, for EXR, linear values.

    Raises
    ------
    ImageNotFoundError, UnsupportedImageError, CorruptImageError
        Each naming the file.
    """
    p = Path(path)
    src = str(p)
    if not p.exists():
        raise ImageNotFoundError(f"image file {src!r} does not exist")
    if not p.is_file():
        raise UnsupportedImageError(f"image path {src!r} is not a file")
    ext = p.suffix.lower()
    if ext not in SUPPORTED_EXTENSIONS:
        raise UnsupportedImageError(f"image file {src!r}: extension {ext or '(none)'!r} not supported; "
                                    f"expected one of {', '.join(SUPPORTED_EXTENSIONS)}")
    if ext == ".exr":
        arr = _read_exr_array(p)
        return decode_array(arr, source=src, is_linear=True)
    try:
        if ext == ".png":
            import imagecodecs

            arr = imagecodecs.png_decode(p.read_bytes())
        elif ext in (".tif", ".tiff"):
            arr = _read_tiff(p)
        else:
            import imageio.v3 as iio

            # grey and CMYK JPEGs converted to RGB by Pillow; EXIF orientation applied (as viewers show it)
            arr = iio.imread(p, plugin="pillow", mode="RGB", rotate=True)
    except ImageFileError:
        raise
    except PermissionError:
        raise ImageFileError(f"image file {src!r} is not readable (permission denied)") from None
    except Exception as exc:  # readers raise OSError, ValueError, RuntimeError, ... on bad data
        raise CorruptImageError(f"cannot decode image file {src!r} as {ext[1:].upper()}: "
                                f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}") from None
    arr = np.asarray(arr)
    if arr.size == 0:
        raise CorruptImageError(f"image file {src!r} decodes to no pixels (truncated or damaged?)")
    if ext in (".tif", ".tiff") and arr.ndim == 4:
        raise UnsupportedImageError(f"image file {src!r}: multi-page TIFF ({arr.shape[0]} pages) not supported")
    return decode_array(arr, source=src, is_linear=False)
