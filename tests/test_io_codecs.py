"""The output files' codecs: the EXR compression and the PNG zlib level (``-D exr_compression``, ``-D png_compression``)."""

import numpy as np
import pytest

from simcapture import io


@pytest.mark.parametrize("compression", io.EXR_COMPRESSIONS)
def test_every_exr_codec_is_lossless_and_recorded(tmp_path, compression):
    """Each ``exr_compression`` reads back bit-exactly (noisy float32 and an exact 0 plane), and the file
    says which codec wrote it; a constant plane shrinks to < 1/4 with the zlib and wavelet codecs."""
    import OpenEXR

    rng = np.random.default_rng(1)
    y, x = np.mgrid[0:64, 0:96]
    smooth = (0.5 + 0.4 * np.sin(x / 9.0) * np.cos(y / 7.0)).astype(np.float32)
    rgb = np.stack([smooth, smooth * 0.5, np.zeros_like(smooth)], -1)
    rgb[..., 0] += rng.normal(0, 1e-3, smooth.shape).astype(np.float32)
    path = io.write_exr(tmp_path / "a.exr", rgb, compression=compression)
    back = io.read_exr(path)["RGB"]
    assert back.dtype == np.float32 and np.array_equal(back, rgb)
    with OpenEXR.File(str(path)) as f:
        codec = "NO" if compression == "none" else compression.upper()
        assert f.header()["compression"] == getattr(OpenEXR.Compression, f"{codec}_COMPRESSION")
    s = io.write_exr(tmp_path / "s.exr", smooth * 0 + np.float32(0.25), compression=compression).stat().st_size
    assert (s < 64 * 96 * 4 / 4) == (compression in ("zip", "zips", "piz"))
    with pytest.raises(ValueError, match="compression 'lzma'"):
        io.write_exr(tmp_path / "b.exr", rgb, compression="lzma")


def test_png_levels_are_lossless_and_level_one_is_the_default(tmp_path):
    """Every zlib level stores the same pixels; the default (1) is larger than 9 on a compressible image but
    reads back the same; a bad level is refused, naming it."""
    import imageio.v3 as iio

    y, x = np.mgrid[0:120, 0:160]
    img = np.stack([(x * 255 // 159), (y * 255 // 119), (x + y) % 7 * 30], -1).astype(np.uint8)
    sizes = {}
    for lvl in (None, 0, 9):
        kw = {} if lvl is None else {"compress_level": lvl}
        p = io.write_png(tmp_path / f"p{lvl}.png", img, **kw)
        assert np.array_equal(iio.imread(p), img)
        sizes[lvl] = p.stat().st_size
    assert io.PNG_COMPRESS_LEVEL == 1 and sizes[0] > sizes[None] > sizes[9]
    with pytest.raises(ValueError, match="compress_level 10"):
        io.write_png(tmp_path / "bad.png", img, compress_level=10)
