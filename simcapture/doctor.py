"""``python -m simcapture doctor``: what works on this machine and what to do when something is missing.

Prints the versions of the numerical stack, which Mitsuba variants actually work (each probed in a
subprocess, see :mod:`simcapture.variants`), which libLLVM drjit picked, and the variant the renderer
will use. Exit code 0 when a working variant exists (even a scalar fallback), 1 otherwise.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from importlib.metadata import PackageNotFoundError, version

from simcapture.variants import VARIANT_CANDIDATES, VariantError, select_variant, working_variants

__all__ = ["main", "package_versions"]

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


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m simcapture doctor", description=__doc__.splitlines()[0])
    ap.add_argument("--refresh", action="store_true", help="re-probe the variants instead of using the cache")
    ap.add_argument("--brief", action="store_true", help="one line per kind")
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
    return rc


if __name__ == "__main__":
    raise SystemExit(main())
