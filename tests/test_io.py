"""Atomic output: a failure while writing never leaves a partial file under the final name."""

import os

import numpy as np
import pytest

from simcapture import io


def test_exr_roundtrip_is_bit_exact_float32(tmp_path):
    rgb = np.random.default_rng(0).random((7, 5, 3)).astype(np.float32) * 1e4
    io.write_exr(tmp_path / "a.exr", rgb, header={"units": "DN"})
    back = io.read_exr(tmp_path / "a.exr")
    np.testing.assert_array_equal(back["RGB"], rgb)
    mono = rgb[..., 0]
    io.write_exr(tmp_path / "m.exr", mono)
    np.testing.assert_array_equal(io.read_exr(tmp_path / "m.exr")["Y"], mono)


def test_interrupted_write_keeps_old_file_and_leaves_no_partial(tmp_path):
    target = tmp_path / "capture.json"
    io.write_json(target, {"v": 1})
    with pytest.raises(KeyboardInterrupt):
        with io.atomic_path(target) as tmp:
            tmp.write_text('{"v": 2, "trunc')
            raise KeyboardInterrupt
    assert io.read_json(target) == {"v": 1}
    assert not [p for p in os.listdir(tmp_path) if p.endswith(io.PARTIAL_SUFFIX)]


def test_nan_in_json_is_refused_not_written(tmp_path):
    with pytest.raises(ValueError):
        io.write_json(tmp_path / "x.json", {"err": float("nan")})
    assert not (tmp_path / "x.json").exists()


def test_bad_inputs_are_named(tmp_path):
    with pytest.raises(ValueError, match="shape"):
        io.write_exr(tmp_path / "b.exr", np.zeros((2, 3, 5)))
    with pytest.raises(FileNotFoundError, match="nope.exr"):
        io.read_exr(tmp_path / "nope.exr")
    (tmp_path / "bad.exr").write_bytes(b"not an exr")
    with pytest.raises(ValueError, match="bad.exr"):
        io.read_exr(tmp_path / "bad.exr")
    (tmp_path / "file").write_text("x")
    with pytest.raises(io.OutputError, match="file"):
        io.ensure_writable_dir(tmp_path / "file")


@pytest.fixture
def read_only_dir(tmp_path):
    """A folder nobody can write, root included: a read-only tmpfs (root ignores permission bits), or,
    for a user without mount rights, a folder of mode 0500."""
    import subprocess

    ro = tmp_path / "ro"
    ro.mkdir()
    if os.geteuid() != 0:
        ro.chmod(0o500)
        yield ro
        ro.chmod(0o700)
        return
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "ro,size=16k", "tmpfs", str(ro)],
                      capture_output=True).returncode != 0:
        pytest.skip("running as root without mount rights: cannot make a folder root may not write")
    try:
        yield ro
    finally:
        subprocess.run(["umount", "-l", str(ro)], capture_output=True)


def test_unwritable_folder_is_a_clear_error(read_only_dir):
    with pytest.raises(io.OutputError, match="not writable"):
        io.ensure_writable_dir(read_only_dir)
    with pytest.raises(io.OutputError, match="not writable|cannot"):
        io.write_json(read_only_dir / "x.json", {})
    assert list(read_only_dir.iterdir()) == []  # and nothing was left behind


def test_written_files_get_umask_permissions_not_mkstemp_0600(tmp_path):
    old = os.umask(0o022)
    try:
        io.write_json(tmp_path / "p.json", {})
    finally:
        os.umask(old)
    assert (os.stat(tmp_path / "p.json").st_mode & 0o777) == 0o644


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
