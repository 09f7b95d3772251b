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
