"""Source images of a dataset: discovery (folders, globs, scikit-image's bundled colour images) and
checked decoding.

A source that cannot become a display image is a *failed sample*, never a crash of the job:
:func:`load_source` raises :class:`SourceError` (a ``ValueError``) whose message is the reason
stored in the manifest. Accepted: 8- or 16-bit RGB, or RGBA whose alpha is fully opaque (the alpha
is dropped), at least ``min_size_px`` on each side. Refused with the reason: unreadable files,
corrupt or unsupported data, grayscale, transparent RGBA, float or other sample types, stacks and
animations, images that are too small (a 1x1 image included).

The default source set, ``"skimage"``, is the colour images that ship inside scikit-image's
``skimage/data`` folder (no download): every bundled PNG/JPEG that passes these same checks.
"""

from __future__ import annotations

import glob
import hashlib
import io
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["IMAGE_SUFFIXES", "SourceError", "SourceFile", "discover_sources", "skimage_colour_images",
           "load_source", "check_source", "decode_source", "crop_box"]

#: File name endings taken from folders (globs and explicit files may name anything).
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".webp", ".gif")


class SourceError(ValueError):
    """A source image that cannot be used; the message is the failure reason recorded for the sample."""


@dataclass(frozen=True)
class SourceFile:
    """One source image: absolute path, its size in bytes and sha256 (``None`` when unreadable)."""

    path: str
    bytes: int | None
    sha256: str | None
    read_error: str | None = None

    def to_dict(self) -> dict:
        return {"path": self.path, "bytes": self.bytes, "sha256": self.sha256}


def _hash_file(path: Path) -> SourceFile:
    try:
        data = path.read_bytes()
    except OSError as exc:
        return SourceFile(str(path), None, None, f"cannot read source image {str(path)!r}: {exc.strerror or exc}")
    return SourceFile(str(path), len(data), hashlib.sha256(data).hexdigest())


def skimage_colour_images() -> list[Path]:
    """The colour images bundled with scikit-image (``skimage/data``) that pass :func:`load_source`."""
    import skimage.data

    folder = Path(skimage.data.__file__).parent
    out = []
    for p in sorted(folder.iterdir()):
        if p.suffix.lower() not in (".png", ".jpg", ".jpeg"):
            continue
        try:
            decode_source(p.read_bytes(), str(p), min_size_px=16)
        except SourceError:
            continue
        out.append(p)
    return out


def discover_sources(entries, base: str | Path = ".") -> list[SourceFile]:
    """Expand source entries into a sorted, de-duplicated list of :class:`SourceFile`.

    Parameters
    ----------
    entries
        Each is ``"skimage"``, a folder (its image files, by :data:`IMAGE_SUFFIXES`, not recursive),
        a glob pattern (``**`` allowed) or a file. Relative ones are taken from ``base``.

    Raises
    ------
    ValueError
        When an entry is neither an existing file or folder nor a glob matching anything.
    """
    base = Path(base)
    paths: set[Path] = set()
    for entry in entries:
        if entry == "skimage":
            paths.update(p.resolve() for p in skimage_colour_images())
            continue
        p = Path(entry).expanduser()
        p = p if p.is_absolute() else base / p
        if p.is_dir():
            paths.update(q.resolve() for q in p.iterdir() if q.is_file() and q.suffix.lower() in IMAGE_SUFFIXES)
        elif p.is_file():
            paths.add(p.resolve())
        elif glob.has_magic(str(p)):
            matched = [Path(q) for q in glob.glob(str(p), recursive=True)]
            files = [q.resolve() for q in matched if q.is_file()]
            if not files:
                raise ValueError(f"sources.images: glob {entry!r} matches no file")
            paths.update(files)
        else:
            raise ValueError(f"sources.images: {entry!r} is not a file, a folder or a glob that matches ({str(p)!r})")
    if not paths:
        raise ValueError(f"sources.images: {list(entries)} gives no image file")
    return [_hash_file(p) for p in sorted(paths)]


def decode_source(data: bytes, name: str, *, min_size_px: int) -> np.ndarray:
    """Decode and check image bytes; return an ``(H, W, 3)`` uint8 or uint16 RGB array (display code values).

    Raises
    ------
    SourceError
        With the reason (corrupt, wrong mode, too small, ...).
    """
    import imageio.v3 as iio

    try:
        img = iio.imread(io.BytesIO(data), extension=Path(name).suffix.lower() or None)
    except Exception as exc:  # imageio/pillow raise many types (OSError, SyntaxError, ValueError, ...)
        raise SourceError(f"cannot decode image {name!r} (corrupt or unsupported format): "
                          f"{type(exc).__name__}: {exc}") from None
    img = np.asarray(img)
    if img.dtype not in (np.uint8, np.uint16):
        raise SourceError(f"wrong mode: image {name!r} has sample type {img.dtype}, expected 8- or 16-bit RGB")
    if img.ndim == 2 or (img.ndim == 3 and img.shape[2] == 1):
        raise SourceError(f"wrong mode: image {name!r} is single-channel (grayscale) {img.shape}; expected RGB")
    if img.ndim == 4 or (img.ndim == 3 and img.shape[2] not in (3, 4)):
        raise SourceError(f"wrong mode: image {name!r} has shape {img.shape}; expected one RGB frame (H, W, 3)")
    if img.shape[2] == 4:
        alpha = img[..., 3]
        if alpha.min() < np.iinfo(img.dtype).max:
            raise SourceError(f"wrong mode: image {name!r} is RGBA with transparent pixels; expected opaque RGB")
        img = img[..., :3]
    h, w = img.shape[:2]
    if min(h, w) < min_size_px:
        raise SourceError(f"too small: image {name!r} is {w}x{h} px; need at least {min_size_px} px on each side "
                          "(sources.min_size_px)")
    return np.ascontiguousarray(img)


def check_source(data: bytes, name: str, *, min_size_px: int, expect_sha256: str | None = None) -> tuple[np.ndarray, str]:
    """Hash and decode a source's bytes (read from disk, or shipped to a Ray worker); return ``(rgb, sha256)``.

    ``expect_sha256`` (from the plan or a manifest record) guards against a source that changed
    since the job was planned.
    """
    sha = hashlib.sha256(data).hexdigest()
    if expect_sha256 is not None and sha != expect_sha256:
        raise SourceError(f"source image {name!r} changed: sha256 {sha[:12]}..., the plan/record has "
                          f"{expect_sha256[:12]}...")
    return decode_source(data, name, min_size_px=min_size_px), sha


def load_source(path: str | os.PathLike, *, min_size_px: int, expect_sha256: str | None = None) -> tuple[np.ndarray, str]:
    """Read, hash and decode one source image; return ``(rgb, sha256)`` (see :func:`check_source`)."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise SourceError(f"cannot read source image {str(path)!r}: {exc.strerror or exc}") from None
    return check_source(data, str(path), min_size_px=min_size_px, expect_sha256=expect_sha256)


def crop_box(shape_hw: tuple[int, int], aspect_w_over_h: float, scale: float, u: float, v: float) -> tuple[int, int, int, int]:
    """Pixel crop ``(x0, y0, width, height)`` of an image of ``shape_hw``.

    The largest crop with the film's aspect is scaled by ``scale`` (0, 1] and placed at the fractions
    ``u, v`` in [0, 1] of the remaining free range (0.5, 0.5: centred). Integer pixels, rounded.
    """
    h, w = shape_hw
    if w / h > aspect_w_over_h:
        ch, cw = h, h * aspect_w_over_h
    else:
        cw, ch = w, w / aspect_w_over_h
    cw, ch = max(1, int(round(cw * scale))), max(1, int(round(ch * scale)))
    cw, ch = min(cw, w), min(ch, h)
    x0 = int(round(u * (w - cw)))
    y0 = int(round(v * (h - ch)))
    return x0, y0, cw, ch
