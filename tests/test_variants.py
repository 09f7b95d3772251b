"""Variant selection: probing in a subprocess survives drjit's abort with an old libLLVM."""

import glob
import os
import subprocess
import sys

import pytest

from simcapture import variants


def test_probe_of_scalar_variant_works():
    res = variants.probe_variant("scalar_rgb")
    assert res["ok"], res


def test_unknown_kind_lists_valid_kinds():
    with pytest.raises(ValueError, match="mono"):
        variants.select_variant("hyperspectral")


def test_forced_variant_that_does_not_exist_is_a_clear_error(monkeypatch):
    monkeypatch.setenv("SIMCAPTURE_VARIANT", "scalar_mono")  # not in the pip wheel
    variants.select_variant.cache_clear()
    try:
        with pytest.raises(variants.VariantError, match="scalar_mono"):
            variants.select_variant("mono")
    finally:
        variants.select_variant.cache_clear()


old_llvm = sorted(glob.glob("/usr/lib/*/libLLVM-1[56].so"))


@pytest.mark.skipif(not old_llvm, reason="no libLLVM 15/16 on this machine to reproduce the abort")
def test_old_libllvm_abort_is_caught_and_scalar_fallback_chosen(tmp_path):
    # In a fresh interpreter with drjit pointed at LLVM 15/16, the LLVM probe aborts (SIGABRT):
    # that must be reported, and mono rendering must fall back to scalar_rgb with a warning.
    env = dict(os.environ, DRJIT_LIBLLVM_PATH=old_llvm[0], XDG_CACHE_HOME=str(tmp_path))
    code = ("import warnings, simcapture.variants as v\n"
            "r = v.probe_variant('llvm_ad_mono'); print('LLVMOK', r['ok'])\n"
            "with warnings.catch_warnings(record=True) as w:\n"
            "    warnings.simplefilter('always'); print('CHOSEN', v.select_variant('mono'), len(w))\n")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert "LLVMOK False" in out.stdout
    assert "CHOSEN scalar_rgb 1" in out.stdout


def test_doctor_reports_a_working_variant():
    out = subprocess.run([sys.executable, "-m", "simcapture", "doctor"], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "mono     rendering uses:" in out.stdout
    assert "mitsuba 3.9.1" in out.stdout
