"""Choosing a Mitsuba variant that really works on this machine.

Mitsuba's pip wheel ships many variants, but whether one *works* depends on the machine: a CUDA
variant needs a GPU and driver, an LLVM variant needs a libLLVM that drjit can use. drjit 1.5 with
Debian 12's default LLVM 15/16 does not fail cleanly: it aborts the whole process ("Cannot select
fminimum") the first time a kernel is compiled. Therefore every candidate is probed **in a
subprocess** that compiles and runs a small ray-intersection kernel, and the result is cached
(per mitsuba version, drjit version and ``DRJIT_LIBLLVM_PATH``) in
``~/.cache/simcapture/variants.json``.

Preference per kind (fastest first):

======== ===================================================== ===================================
kind     candidates                                            note
======== ===================================================== ===================================
mono     cuda_ad_mono, llvm_ad_mono, scalar_rgb                the wheel has no ``scalar_mono``:
                                                               the scalar fallback renders RGB with
                                                               equal channels (slower, stated)
rgb      cuda_ad_rgb, llvm_ad_rgb, scalar_rgb
spectral cuda_ad_spectral, llvm_ad_spectral, scalar_spectral
======== ===================================================== ===================================

``SIMCAPTURE_VARIANT`` forces a variant (it is still probed; an unusable forced variant is an error).
Falling back to a scalar variant prints a warning that says why and what to install.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import warnings
from functools import lru_cache
from pathlib import Path

__all__ = ["VARIANT_CANDIDATES", "VariantError", "probe_variant", "working_variants", "select_variant", "set_variant"]

VARIANT_CANDIDATES: dict[str, tuple[str, ...]] = {
    "mono": ("cuda_ad_mono", "llvm_ad_mono", "scalar_rgb"),
    "rgb": ("cuda_ad_rgb", "llvm_ad_rgb", "scalar_rgb"),
    "spectral": ("cuda_ad_spectral", "llvm_ad_spectral", "scalar_spectral"),
}

LLVM_HINT = ("drjit's LLVM backend needs libLLVM >= 17 (Debian 12: `apt-get install -y libllvm19`; "
             "or point DRJIT_LIBLLVM_PATH at a libLLVM.so); scripts/setup.sh does this when run as root")
CUDA_HINT = "CUDA variants need an NVIDIA GPU with a working driver"


class VariantError(RuntimeError):
    """No usable Mitsuba variant (or a forced one that does not work)."""


# The probe compiles and runs a kernel: scene construction, ray_intersect and a min/max reduction
# (the operation that aborts with an old libLLVM). It prints one JSON line.
_PROBE = r"""
import json, sys
v = sys.argv[1]
import mitsuba as mi, drjit as dr
mi.set_variant(v)
scene = mi.load_dict({"type": "scene", "s": {"type": "sphere", "radius": 1.0}})
ray = mi.Ray3f(mi.Point3f(0, 0, -5), mi.Vector3f(0, 0, 1))
si = scene.ray_intersect(ray)
import numpy as np
t = float(np.asarray(dr.minimum(si.t, 10.0)).ravel()[0])
llvm = None
if v.startswith("llvm"):
    llvm = ".".join(map(str, dr.detail.llvm_version()))
    try:
        libs = [l.split()[-1] for l in open("/proc/self/maps") if "libLLVM" in l]
        llvm = f"{llvm} ({libs[0]})" if libs else llvm
    except OSError:
        pass
print(json.dumps({"ok": abs(t - 4.0) < 1e-4, "t": t, "llvm": llvm}))
"""


def _cache_file() -> Path:
    base = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache"))
    return base / "simcapture" / "variants.json"


def _cache_key() -> str:
    from importlib.metadata import version

    import glob

    # the set of libLLVM files on the machine is part of the key: installing libllvm19 re-probes
    llvm_files = sorted(glob.glob("/usr/lib/*/libLLVM*.so*") + glob.glob("/usr/lib/llvm-*/lib/libLLVM*.so*"))
    return "|".join([sys.executable, version("mitsuba"), version("drjit"),
                     os.environ.get("DRJIT_LIBLLVM_PATH", ""), ",".join(llvm_files)])


def probe_variant(variant: str, timeout_s: float = 120.0) -> dict:
    """Run the probe kernel for ``variant`` in a fresh interpreter.

    Returns
    -------
    dict
        ``{"variant", "ok": bool, "reason": str | None, "llvm": str | None}``. A crash of the
        subprocess (e.g. drjit's abort with an old libLLVM) is reported as ``ok=False`` with the
        tail of its stderr, never propagated.
    """
    try:
        proc = subprocess.run([sys.executable, "-c", _PROBE, variant], capture_output=True, text=True, timeout=timeout_s)
    except subprocess.TimeoutExpired:
        return {"variant": variant, "ok": False, "reason": f"probe timed out after {timeout_s:.0f} s", "llvm": None}
    lines = [l for l in proc.stdout.splitlines() if l.startswith("{")]
    if proc.returncode == 0 and lines:
        res = json.loads(lines[-1])
        if res.get("ok"):
            return {"variant": variant, "ok": True, "reason": None, "llvm": res.get("llvm")}
        return {"variant": variant, "ok": False, "reason": f"probe intersection wrong (t={res.get('t')})", "llvm": res.get("llvm")}
    lines = proc.stderr.strip().splitlines() or [f"exit code {proc.returncode}"]
    # an LLVM abort prints its cause ("LLVM ERROR: Cannot select ...") before a long dump
    err = next((l for l in lines if "LLVM ERROR" in l or "Cannot select" in l), lines[-1]).strip()[:300]
    llvm_trouble = variant.startswith("llvm") and any(w in proc.stderr for w in ("LLVM", "fminimum", "libLLVM"))
    hint = LLVM_HINT if llvm_trouble else CUDA_HINT if variant.startswith("cuda") else ""
    reason = f"{err} (exit code {proc.returncode})" + (f"; {hint}" if hint else "")
    return {"variant": variant, "ok": False, "reason": reason, "llvm": None}


def working_variants(kind: str | None = None, *, refresh: bool = False) -> dict[str, dict]:
    """Probe results for the candidates of ``kind`` (all kinds when None), cached on disk."""
    names = sorted({v for k, vs in VARIANT_CANDIDATES.items() if kind in (None, k) for v in vs})
    cache_path = _cache_file()
    try:
        cache = json.loads(cache_path.read_text())
    except (OSError, ValueError):
        cache = {}
    key = _cache_key()
    entry = cache.get(key, {}) if not refresh else {}
    import mitsuba as mi

    available = set(mi.variants())
    out, changed = {}, False
    for v in names:
        if v not in available:
            out[v] = {"variant": v, "ok": False, "reason": "not compiled into this mitsuba build", "llvm": None}
            continue
        if v not in entry:
            entry[v] = probe_variant(v)
            changed = True
        out[v] = entry[v]
    if changed:
        cache[key] = entry
        try:
            from simcapture.io import write_json

            write_json(cache_path, cache)
        except OSError:
            pass  # a read-only home only costs a re-probe next time
    return out


@lru_cache(maxsize=None)
def select_variant(kind: str = "mono") -> str:
    """Name of the fastest working variant of ``kind`` ("mono", "rgb" or "spectral").

    Raises
    ------
    ValueError
        For an unknown ``kind``.
    VariantError
        When no candidate works, or ``SIMCAPTURE_VARIANT`` names one that does not.
    """
    if kind not in VARIANT_CANDIDATES:
        raise ValueError(f"variant kind {kind!r} unknown; expected one of {sorted(VARIANT_CANDIDATES)}")
    forced = os.environ.get("SIMCAPTURE_VARIANT")
    if forced:
        res = working_variants(None).get(forced) or probe_variant(forced)
        if not res["ok"]:
            raise VariantError(f"SIMCAPTURE_VARIANT={forced!r} does not work here: {res['reason']}")
        return forced
    results = working_variants(kind)
    for v in VARIANT_CANDIDATES[kind]:
        if results[v]["ok"]:
            if v.startswith("scalar"):
                why = "; ".join(f"{c}: {results[c]['reason']}" for c in VARIANT_CANDIDATES[kind] if c != v)
                warnings.warn(f"falling back to the slow scalar Mitsuba variant {v!r} ({why}). "
                              f"Run `python -m simcapture doctor` for details.", RuntimeWarning, stacklevel=2)
            return v
    raise VariantError("no Mitsuba variant works on this machine: "
                       + "; ".join(f"{v}: {results[v]['reason']}" for v in VARIANT_CANDIDATES[kind]))


def set_variant(kind: str = "mono") -> str:
    """Select (see :func:`select_variant`) and activate the variant; returns its name."""
    import mitsuba as mi

    v = select_variant(kind)
    if mi.variant() != v:
        mi.set_variant(v)
    return v
