"""Atomic file output and image I/O shared by every stage.

Every file the project writes goes through :func:`atomic_path`: the data is written to a temporary
name in the destination folder, flushed to disk (``fsync``) and then renamed over the final name
with :func:`os.replace`, which is atomic on POSIX file systems. A crash, ``kill -9`` or Ctrl-C leaves
either the old file or the new one, never a half-written file under the final name. Temporary files
carry the suffix ``.partial`` so that a cleanup (e.g. the dataset job's resume) can find leftovers.

EXR files are written with the OpenEXR package (float32, ZIP compression unless another lossless codec of
:data:`EXR_COMPRESSIONS` is asked for); PNGs with imageio (scikit-image's I/O backend, Pillow's zlib at the level asked
for, :data:`PNG_COMPRESS_LEVEL` by default).
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from pathlib import Path
from typing import Iterator, Mapping

import numpy as np

__all__ = [
    "PARTIAL_SUFFIX",
    "OutputError",
    "atomic_path",
    "ensure_writable_dir",
    "fsync_dir",
    "write_exr",
    "read_exr",
    "write_png",
    "to_uint8",
    "write_text",
    "write_json",
    "read_json",
    "sha256_file",
    "sha256_json",
    "source_hash",
]

PARTIAL_SUFFIX = ".partial"
#: OpenEXR's lossless codecs by name (``write_exr(compression=)``): zip = zlib on 16-line blocks (the default),
#: zips = on single lines, piz = wavelet + Huffman, rle = run lengths, none
EXR_COMPRESSIONS = ("zip", "zips", "piz", "rle", "none")
#: default zlib level of :func:`write_png`. Measured on a 6000x4000 8-bit capture preview (one core, loaded machine):
#: level 1 2.9 s / 40.3 MB, 3 4.2 s / 39.3 MB, 6 (Pillow's default) 14.3 s / 34.3 MB: 1 is ~5x faster for 17 % more
PNG_COMPRESS_LEVEL = 1


class OutputError(OSError):
    """An output folder or file that cannot be written (permission, disk full, not a folder)."""


def cache_root() -> Path:
    """The folder of simcapture's on-disk caches: ``$XDG_CACHE_HOME/simcapture`` (``~/.cache/simcapture``).
    Each cache lives in its own subfolder (``psf/``, ``image_point/``) and may be redirected by its own
    environment variable."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "simcapture"


def ensure_writable_dir(path: str | os.PathLike) -> Path:
    """Create ``path`` (and parents) and check that files can be created in it.

    Raises
    ------
    OutputError
        Naming the folder and the reason, when it cannot be created or written.
    """
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise OutputError(f"output folder {str(path)!r} exists and is not a folder") from None
    except OSError as exc:
        raise OutputError(f"cannot create output folder {str(path)!r}: {exc.strerror}") from None
    if not os.access(path, os.W_OK | os.X_OK):
        raise OutputError(f"output folder {str(path)!r} is not writable (check its permissions)")
    return path


def fsync_dir(path: str | os.PathLike) -> None:
    """Flush a folder's entries (renames into it) to disk, so a rename survives a power cut."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; on success rename it to ``path`` atomically.

    On any exception (including ``KeyboardInterrupt``) the temporary file is removed and ``path``
    is left untouched.
    """
    path = Path(path)
    ensure_writable_dir(path.parent)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=path.suffix + PARTIAL_SUFFIX, dir=path.parent)
    os.close(fd)
    # mkstemp creates the file 0600; give the final file the permissions a plain open() would (umask)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    tmp = Path(tmp)
    try:
        yield tmp
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise


def _channel_dict(data: np.ndarray | Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    if isinstance(data, Mapping):
        out = {str(k): np.ascontiguousarray(v, dtype=np.float32) for k, v in data.items()}
    else:
        arr = np.asarray(data, dtype=np.float32)
        if arr.ndim == 2:
            out = {"Y": np.ascontiguousarray(arr)}
        elif arr.ndim == 3 and arr.shape[2] in (3, 4):
            # interleaved: OpenEXR reads the (H, W, 3|4) array in place and names the channels R, G, B(, A)
            return {{3: "RGB", 4: "RGBA"}[arr.shape[2]]: np.ascontiguousarray(arr)}
        elif arr.ndim == 3 and arr.shape[2] == 1:
            out = {"Y": np.ascontiguousarray(arr[..., 0])}
        else:
            raise ValueError(f"write_exr: expected an (H, W), (H, W, 1|3|4) array or a dict of channels, got shape {arr.shape}")
    shapes = {v.shape for v in out.values()}
    if len(shapes) != 1 or len(next(iter(shapes))) != 2:
        raise ValueError(f"write_exr: all channels must be 2-D of one shape, got {sorted(shapes)}")
    return out


def write_exr(path: str | os.PathLike, data: np.ndarray | Mapping[str, np.ndarray],
              header: Mapping[str, str] | None = None, *, compression: str = "zip") -> Path:
    """Write float32 channels to an OpenEXR file atomically.

    Parameters
    ----------
    data
        ``(H, W)`` (channel ``Y``), ``(H, W, 3)`` (``R, G, B``), ``(H, W, 4)`` (``R, G, B, A``) or a dict
        of channel name -> ``(H, W)`` array.
    header
        Extra string attributes stored in the EXR header (e.g. units).
    compression
        One of :data:`EXR_COMPRESSIONS` (all lossless: the same pixels read back).
    """
    import OpenEXR

    if compression not in EXR_COMPRESSIONS:
        raise ValueError(f"write_exr: compression {compression!r} is not one of {', '.join(EXR_COMPRESSIONS)}")
    channels = _channel_dict(data)
    codec = "NO" if compression == "none" else compression.upper()
    hdr = {"compression": getattr(OpenEXR, f"{codec}_COMPRESSION"), "type": OpenEXR.scanlineimage}
    for k, v in (header or {}).items():
        hdr[str(k)] = str(v)
    path = Path(path)
    with atomic_path(path) as tmp:
        try:
            with OpenEXR.File(hdr, channels) as f:
                f.write(str(tmp))
        except RuntimeError as exc:  # OpenEXR reports ENOSPC/EIO as a bare RuntimeError
            raise OutputError(f"cannot write EXR file {str(path)!r}: {exc}") from None
    return path


def read_exr(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Read every channel of an EXR file as float32 arrays keyed by channel name.

    Multi-channel groups are split: ``R, G, B`` are returned as ``"R"``, ``"G"``, ``"B"`` and, for
    convenience, stacked as ``"RGB"`` of shape ``(H, W, 3)``.
    """
    import OpenEXR

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"EXR file {str(path)!r} does not exist")
    try:
        with OpenEXR.File(str(path), separate_channels=True) as f:
            chans = {name: np.array(ch.pixels, dtype=np.float32) for name, ch in f.channels().items()}
    except Exception as exc:  # OpenEXR raises bare RuntimeError on corrupt data
        raise ValueError(f"cannot read EXR file {str(path)!r}: {exc}") from None
    if all(c in chans for c in "RGB"):
        chans["RGB"] = np.stack([chans["R"], chans["G"], chans["B"]], axis=-1)
    return chans


def to_uint8(image) -> np.ndarray:
    """A float image in [0, 1] as uint8 (NaN -> 0, clipped, rounded to the nearest of 255 steps); integer
    images are returned as they are."""
    img = np.asarray(image)
    if img.dtype.kind == "f":
        img = np.round(np.clip(np.nan_to_num(img, nan=0.0), 0.0, 1.0) * 255.0).astype(np.uint8)
    return img


def write_png(path: str | os.PathLike, image: np.ndarray, *, compress_level: int = PNG_COMPRESS_LEVEL) -> Path:
    """Write an image with values in [0, 1] (float) or uint8/uint16 as PNG, atomically; ``compress_level``: zlib
    0-9 (lossless at every level; :data:`PNG_COMPRESS_LEVEL`)."""
    import imageio.v3 as iio  # scikit-image's own image I/O backend

    if not (isinstance(compress_level, (int, np.integer)) and 0 <= compress_level <= 9):
        raise ValueError(f"write_png: compress_level {compress_level!r} must be an integer 0-9")
    img = to_uint8(image)
    path = Path(path)
    with atomic_path(path) as tmp:
        iio.imwrite(str(tmp), img, extension=".png", compress_level=int(compress_level))
    return path


def _json_default(obj):
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` to ``path`` atomically (:func:`atomic_path`)."""
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_text(text)
    return path


def write_json(path: str | os.PathLike, obj) -> Path:
    """Write ``obj`` as indented JSON atomically (numpy scalars/arrays and paths are converted)."""
    return write_text(path, json.dumps(obj, indent=2, default=_json_default, allow_nan=False) + "\n")


def read_json(path: str | os.PathLike):
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"JSON file {str(path)!r} does not exist") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"JSON file {str(path)!r} is not valid JSON: {exc}") from None


def sha256_file(path: str | os.PathLike) -> str:
    """SHA-256 (hex) of a file's bytes, read in 1 MiB chunks (a large capture is never held whole)."""
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def sha256_json(doc, *, default=None) -> str:
    """SHA-256 (hex) of ``doc`` as canonical JSON (sorted keys): the key of every disk cache and config digest.
    ``default``: how values JSON cannot encode are written (``None``: they are an error)."""
    import hashlib

    return hashlib.sha256(json.dumps(doc, sort_keys=True, default=default).encode()).hexdigest()


def source_hash(files) -> str:
    """SHA-256 (hex) of the source of ``files`` (paths relative to the ``simcapture`` package, in order; a missing
    file hashes as ``<missing>``): the code part of every disk-cache key (PSF maps, operators, focus)."""
    import hashlib

    root = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for rel in files:
        p = root / rel
        h.update(rel.encode())
        h.update(p.read_bytes() if p.exists() else b"<missing>")
    return h.hexdigest()
