"""``python -m simcapture.dataset {generate,status,verify,reproduce}``.

Exit codes: 0 success (failed samples are data, listed in the summary), 1 ``verify`` found problems
or ``reproduce`` differs, 2 bad config / arguments / not a dataset / Ray cannot start or join the
cluster, 3 the job stopped on an output error (disk full, permission), a crashed pool worker or a
Ray node that cannot run samples (missing package): the manifest is consistent and a rerun resumes;
130 interrupted.
"""

from __future__ import annotations

import argparse
import json
import sys

__all__ = ["main"]


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m simcapture.dataset", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    g = sub.add_parser("generate", help="render (or resume) the dataset of a config")
    g.add_argument("config", help="TOML config (see configs/dataset/)")
    g.add_argument("--out", help="output folder (default: the config's job.output)")
    g.add_argument("--workers", type=int, help="worker processes / Ray tasks at once (default: one per core; "
                   "Ray: per cluster CPU)")
    g.add_argument("--executor", choices=("pool", "ray"), default="pool")
    g.add_argument("--address", help="Ray: HOST:PORT or 'auto' joins a cluster; default: a local Ray "
                   "(or RAY_ADDRESS when set); 'local' always starts one")
    g.add_argument("--retries", type=int, default=None,
                   help="Ray: resubmissions of a sample whose worker or node is lost (default 3)")
    g.add_argument("--runtime-env", help="Ray: a runtime_env for nodes without the package, as JSON or a .json "
                   "file, e.g. '{\"pip\": [\"simcapture[ray]\"]}' or '{\"py_modules\": [\"/path/to/simcapture\"]}'")
    g.add_argument("--stall-timeout", type=float, default=None,
                   help="Ray: report when no sample started or finished for this many seconds (default 300)")
    g.add_argument("--stall-abort", type=float, default=None,
                   help="Ray: stop the job (exit 3, a rerun resumes) after this many seconds without progress")
    g.add_argument("--threads", type=int, help="render threads per worker (default: cores / workers; Ray: 1)")
    g.add_argument("--retry-failed", action="store_true", help="render failed samples again")
    g.add_argument("--limit", type=int, help="render at most this many unfinished samples")
    g.add_argument("--no-progress", action="store_true", help="no progress bar")
    s = sub.add_parser("status", help="counts per status and split")
    s.add_argument("out")
    s.add_argument("--json", action="store_true")
    v = sub.add_parser("verify", help="re-hash every file of every done sample")
    v.add_argument("out")
    r = sub.add_parser("reproduce", help="re-render one sample from its record and compare checksums")
    r.add_argument("out")
    r.add_argument("sample_id")
    r.add_argument("--dest", help="folder for the re-rendered sample (default: a temp folder)")
    return ap


def _ray_options(args) -> dict:
    """The Ray-only options given on the command line (``generate(ray_options=...)``)."""
    opts = {k: v for k, v in (("retries", args.retries), ("stall_s", args.stall_timeout),
                              ("stall_abort_s", args.stall_abort)) if v is not None}
    if args.runtime_env:
        from pathlib import Path

        text = args.runtime_env
        if text.lstrip()[:1] not in ("{", "["):      # else a file
            path = Path(text)
            if not path.is_file():
                raise ValueError(f"--runtime-env: {text!r} is neither JSON nor a file")
            text = path.read_text()
        try:
            env = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ValueError(f"--runtime-env: not valid JSON ({exc})") from None
        if not isinstance(env, dict):
            raise ValueError(f"--runtime-env: got {type(env).__name__}, expected a JSON object")
        opts["runtime_env"] = env
    if opts and args.executor != "ray":
        raise ValueError("--retries, --runtime-env, --stall-timeout and --stall-abort apply to --executor ray only")
    return opts


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    from .config import ConfigError
    from .job import JobError
    from .ray_executor import ClusterError
    from .worker import FatalOutputError

    try:
        if args.cmd == "generate":
            from .job import generate

            summary = generate(args.config, out=args.out, workers=args.workers, executor=args.executor,
                               address=args.address, retry_failed=args.retry_failed, limit=args.limit,
                               progress=not args.no_progress, threads=args.threads, ray_options=_ray_options(args))
            print(summary.format())
            return 3 if summary.fatal else 0
        if args.cmd == "status":
            from .inspection import status

            st = status(args.out)
            if args.json:
                print(json.dumps(st, indent=2))
            else:
                err = st["mean_mc_rel_error"]
                print(f"{st['out']}: {st['done']} done, {st['failed']} failed, {st['pending']} pending of "
                      f"{st['planned']} planned; {st['bytes'] / 2**20:.1f} MiB; "
                      f"mean MC rel. error {'n/a' if err is None else f'{100 * err:.2f} %'}"
                      + ("" if st.get("mean_total_rel_error") is None
                         else f", mean total rel. error {100 * st['mean_total_rel_error']:.2f} %"))
                for split, counts in st["by_split"].items():
                    print(f"  {split}: " + ", ".join(f"{v} {k}" for k, v in sorted(counts.items())))
                for sid, reason in list(st["failures"].items())[:20]:
                    print(f"  failed {sid}: {reason}")
                for p in st["manifest_problems"]:
                    print(f"  manifest: {p}")
            return 0
        if args.cmd == "verify":
            from .inspection import verify

            rep = verify(args.out)
            print(rep.format())
            return 0 if rep.ok else 1
        if args.cmd == "reproduce":
            from .inspection import reproduce

            res = reproduce(args.out, args.sample_id, args.dest)
            print(json.dumps(res, indent=2))
            return 0 if res["identical"] else 1
    except FatalOutputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 3
    except (ConfigError, JobError, ClusterError, FileNotFoundError, KeyError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted: the manifest is consistent; rerun to resume", file=sys.stderr)
        return 130
    return 2


if __name__ == "__main__":
    raise SystemExit(main())
