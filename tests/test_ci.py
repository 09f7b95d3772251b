"""The CI entry point fails, with a message, on a machine that lacks what the suite needs.

``.ci/run`` sets ``SIMCAPTURE_CI=1`` and runs ``make test``, whose first step is ``simcapture doctor
--ci``. The machine without libLLVM >= 17 is made by pointing drjit at a missing library in a
subprocess (``DRJIT_LIBLLVM_PATH=/nonexistent``, its own variant cache).
"""

import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _env(tmp_path, **extra):
    env = dict(os.environ, XDG_CACHE_HOME=str(tmp_path / "cache"), **extra)
    env.pop("SIMCAPTURE_VARIANT", None)
    return env


def test_ci_check_fails_without_a_jit_variant(tmp_path):
    r = subprocess.run(["make", "--no-print-directory", "-C", str(REPO), "ci-check", f"PY={sys.executable}"],
                       env=_env(tmp_path, DRJIT_LIBLLVM_PATH="/nonexistent"), capture_output=True, text=True,
                       timeout=600)
    assert r.returncode != 0, r.stdout + r.stderr
    assert "simcapture doctor --ci: error: no JIT Mitsuba variant works" in r.stderr
    assert "libllvm19" in r.stderr  # and says what to install


def test_ci_check_names_exactly_what_is_missing(tmp_path, mono_variant):
    """``doctor --ci`` fails only for what this machine lacks (here, usually nothing: rc 0)."""
    import importlib.util
    import shutil

    missing = [m for m in ("ray", "optiland") if importlib.util.find_spec(m) is None]
    missing += [] if shutil.which("chromium") or shutil.which("chromium-browser") else ["chromium"]
    missing += [] if mono_variant.startswith(("llvm_", "cuda_")) else ["no JIT"]
    r = subprocess.run([sys.executable, "-m", "simcapture", "doctor", "--brief", "--ci"],
                       env=_env(tmp_path), capture_output=True, text=True, timeout=600)
    errors = [ln for ln in r.stderr.splitlines() if ln.startswith("simcapture doctor --ci: error:")]
    assert (r.returncode != 0) == bool(missing), r.stdout + r.stderr
    assert len(errors) == len(missing) and all(any(m in e for e in errors) for m in missing), errors


def test_ci_run_goes_through_the_strict_check():
    """``.ci/run`` exports SIMCAPTURE_CI=1, and with it ``make test`` runs ``doctor --ci`` before pytest."""
    assert "export SIMCAPTURE_CI=1" in (REPO / ".ci" / "run").read_text()
    r = subprocess.run(["make", "--no-print-directory", "-n", "-C", str(REPO), "test", f"PY={sys.executable}"],
                       env=dict(os.environ, SIMCAPTURE_CI="1"), capture_output=True, text=True, timeout=60)
    lines = r.stdout.splitlines()
    doctor = next(i for i, ln in enumerate(lines) if "simcapture doctor --brief --ci" in ln)
    assert doctor < next(i for i, ln in enumerate(lines) if "-m pytest" in ln)


def test_a_skip_fails_the_suite_in_ci_mode(tmp_path):
    """Under SIMCAPTURE_CI=1 a skip (not for a GPU) fails pytest and is named at the end."""
    (tmp_path / "conftest.py").write_text((REPO / "tests" / "conftest.py").read_text())
    (tmp_path / "test_x.py").write_text("import pytest\n\n"
                                        "def test_needs_tool():\n    pytest.skip('tool X is not installed')\n\n"
                                        "def test_needs_gpu():\n    pytest.skip('needs a CUDA GPU')\n")
    args = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(tmp_path)]
    strict = subprocess.run(args, env=dict(os.environ, SIMCAPTURE_CI="1"), capture_output=True, text=True,
                            cwd=tmp_path, timeout=120)
    assert strict.returncode == 1, strict.stdout
    assert "test_needs_tool: Skipped: tool X is not installed" in strict.stdout and "test_needs_gpu:" not in strict.stdout
    lenient = subprocess.run(args, env={k: v for k, v in os.environ.items() if k != "SIMCAPTURE_CI"},
                             capture_output=True, text=True, cwd=tmp_path, timeout=120)
    assert lenient.returncode == 0, lenient.stdout
