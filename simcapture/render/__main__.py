"""``python -m simcapture.render SCENE.xml [-D name=value ...] [--method trace|fast] [--preview] [--save-bands] [--out DIR]``

Renders one capture of the scene's display image and writes it into the output folder (``-D out=``
or ``--out``; default the scene's ``out``). Errors are one line on stderr (exit code 2); Ctrl-C
stops cleanly (exit code 130) and leaves no half-written file: every file is written under a
temporary name and renamed, and ``capture.json`` is written last.
"""

from __future__ import annotations

import argparse
import sys

__all__ = ["main", "PREVIEW_DEFINES"]

#: ``--preview``: a quick look (each only where the user did not set it with -D).
PREVIEW_DEFINES = {"resolution": "300x200", "spp": "16", "gt_spp": "16", "batches": "2"}


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m simcapture.render",
                                 description="Render a capture through the thin-plate lens (Mitsuba 3).")
    ap.add_argument("scene", help="scene file, e.g. scenes/lcd.xml")
    ap.add_argument("-D", dest="defines", action="append", default=[], metavar="NAME=VALUE",
                    help="override a scene parameter (image, lens, spp, resolution, bands, exposure, iso, seed, out, ...)")
    ap.add_argument("--method", choices=("trace", "fast"), default="trace",
                    help="trace: Mitsuba path tracing (default); fast: PSF-based (simcapture.psf.fast)")
    ap.add_argument("--preview", action="store_true", help=f"quick mode: {PREVIEW_DEFINES}")
    ap.add_argument("--save-bands", action="store_true", help="also write bands.exr (per-band film irradiance)")
    ap.add_argument("--out", help="output folder (same as -D out=DIR)")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    return ap


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    from simcapture import io
    from simcapture.display import ImageFileError

    from .params import ParameterError, parse_defines, resolve_params

    try:
        defines = parse_defines(args.defines)
        if args.out:
            defines["out"] = args.out
        if args.preview:
            for k, v in PREVIEW_DEFINES.items():
                defines.setdefault(k, v)
        # check everything that is cheap to check before the scene is loaded
        params = resolve_params(args.scene, defines)
        out = io.ensure_writable_dir(params.out)
        from .session import CaptureSession, load_image

        load_image(params.image)
        sess = CaptureSession(args.scene, defines, method=args.method, progress=not args.no_progress)
        rec = sess.capture(out_dir=out, save_bands=args.save_bands)
    except KeyboardInterrupt:
        print("simcapture.render: interrupted; no partial files were left", file=sys.stderr)
        return 130
    except (ParameterError, ImageFileError, io.OutputError, FileNotFoundError, ValueError) as exc:
        print(f"simcapture.render: error: {exc}", file=sys.stderr)
        return 2
    err, tot = rec.get("mc_rel_error"), rec.get("total_rel_error")
    err_s = (f", total rel. error {100 * tot:.1f} %" if tot is not None else "") + \
        (f" (MC {100 * err:.1f} %; biases in capture.json error_budget)" if err is not None else "")
    names = ", ".join(sorted(rec["files"]))
    print(f"wrote {names} to {rec['out_dir']}/ ({rec['times_s']['total']:.1f} s, {rec['spp']} spp, "
          f"{len(rec['bands']['per_band'])} bands, variant {rec['variant']}{err_s})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
