"""``python -m simcapture doctor``: what works on this machine and what to do when something is missing.

Prints the versions of the numerical stack, which Mitsuba variants actually work (each probed in a
subprocess, see :mod:`simcapture.variants`), which libLLVM drjit picked, and the variant the renderer
will use. Exit code 0 when a working variant exists (even a scalar fallback), 1 otherwise.

``--ci`` (``.ci/run``) is stricter: it also fails, with one line per missing piece and what to install,
when there is no JIT variant (libLLVM >= 17; the scalar fallback would silently skip the JIT tests),
or when Ray, optiland (the optics oracle) or chromium (the viewer test) is missing.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from importlib.metadata import PackageNotFoundError, version

from simcapture.variants import VARIANT_CANDIDATES, VariantError, select_variant, working_variants

__all__ = ["main", "package_versions", "ci_problems"]

PACKAGES = ("mitsuba", "drjit", "numpy", "torch", "colour-science", "colour-demosaicing", "scikit-image", "OpenEXR", "scipy")


def package_versions() -> dict[str, str | None]:
    """Installed version of each package the simulator needs (None when missing)."""
    out = {}
    for p in PACKAGES:
        try:
            out[p] = version(p)
        except PackageNotFoundError:
            out[p] = None
    return out


def ci_problems(results: dict[str, dict]) -> list[str]:
    """What a CI machine lacks (empty when complete): a JIT variant, Ray, optiland, chromium."""
    import importlib.util
    import shutil

    from simcapture.variants import LLVM_HINT

    problems = []
    if not any(r["ok"] for v, r in results.items() if v.startswith(("llvm_", "cuda_"))):
        why = (results.get("llvm_ad_mono") or {}).get("reason") or "not probed"
        problems.append(f"no JIT Mitsuba variant works, the JIT tests cannot run (llvm_ad_mono: "
                        f"{why.splitlines()[0][:300]}): {LLVM_HINT}")
    for mod, what in (("ray", "Ray (the cluster executor's tests): pip install 'simcapture[ray]'"),
                      ("optiland", "optiland (the optics oracle): pip install -e '.[test]'")):
        if importlib.util.find_spec(mod) is None:
            problems.append(f"{mod} is not installed: {what}")
    if not any(shutil.which(c) for c in ("chromium", "chromium-browser")):
        problems.append("chromium is not installed (the viewer test): apt-get install -y chromium")
    return problems


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m simcapture doctor", description=__doc__.splitlines()[0])
    ap.add_argument("--refresh", action="store_true", help="re-probe the variants instead of using the cache")
    ap.add_argument("--brief", action="store_true", help="one line per kind")
    ap.add_argument("--ci", action="store_true",
                    help="also fail when a CI requirement is missing (JIT variant, Ray, optiland, chromium)")
    args = ap.parse_args(argv)

    vers = package_versions()
    missing = [p for p, v in vers.items() if v is None]
    print("simcapture doctor")
    print("  python " + sys.version.split()[0] + "  " + "  ".join(f"{p} {v or 'MISSING'}" for p, v in vers.items()))
    if missing:
        print(f"  missing packages: {', '.join(missing)} -> run scripts/setup.sh (or `make setup`)")
        if "mitsuba" in missing or "drjit" in missing:
            return 1
    results = working_variants(None, refresh=args.refresh)
    if not args.brief:
        print("  Mitsuba variants (probed in a subprocess):")
        for v, r in results.items():
            status = "ok" if r["ok"] else f"no: {r['reason']}"
            extra = f"  [libLLVM {r['llvm']}]" if r.get("llvm") else ""
            print(f"    {v:22s} {status}{extra}")
    llvm = next((r["llvm"] for r in results.values() if r.get("llvm")), None)
    print(f"  libLLVM used by drjit: {llvm or 'none working (' + 'apt-get install -y libllvm19' + ')'}")
    rc = 0
    for kind in VARIANT_CANDIDATES:
        try:
            with warnings.catch_warnings():  # the table above already says why a fallback happens
                warnings.simplefilter("ignore", RuntimeWarning)
                chosen = select_variant(kind)
            note = "  (scalar fallback: slow)" if chosen.startswith("scalar") else ""
            print(f"  {kind:8s} rendering uses: {chosen}{note}")
        except VariantError as exc:
            print(f"  {kind:8s} rendering: NONE ({exc})")
            rc = 1
    if args.ci:
        for p in ci_problems(results):
            print(f"simcapture doctor --ci: error: {p}", file=sys.stderr)
            rc = 1
    return rc


if __name__ == "__main__":
    raise SystemExit(main())
