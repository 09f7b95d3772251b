"""``status``, ``verify`` and ``reproduce``: reading a dataset folder back.

- :func:`status`: counts per status and split from the manifest and ``job.json`` (no hashing).
- :func:`verify`: re-hashes every file of every ``done`` sample and reports missing files, size or
  sha256 mismatches, corrupt manifest lines; leftovers (``.tmp-*`` folders, sample folders without
  a ``done`` record) are listed as notes. ``ok`` is false when any file is wrong.
- :func:`reproduce`: renders one sample again **from its manifest record alone** into another
  folder and compares the image files' checksums with the record.
"""

from __future__ import annotations

import collections
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from simcapture import io

from .manifest import MANIFEST_NAME, latest_records, mean_of, read_manifest
from .worker import TMP_PREFIX, file_digests, run_sample

__all__ = ["VerifyReport", "verify", "status", "reproduce"]


@dataclass
class VerifyReport:
    checked_files: int = 0
    checked_samples: int = 0
    problems: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems

    def format(self) -> str:
        head = (f"verify: {self.checked_samples} done samples, {self.checked_files} files checked: "
                + ("OK" if self.ok else f"{len(self.problems)} problem(s)"))
        return "\n".join([head] + [f"  BAD  {p}" for p in self.problems] + [f"  note {n}" for n in self.notes])


def _require_dataset(out: Path) -> None:
    if not (out / MANIFEST_NAME).exists() and not (out / "job.json").exists():
        raise FileNotFoundError(f"{str(out)!r} is not a dataset folder (no {MANIFEST_NAME} or job.json)")


def verify(out: str | Path) -> VerifyReport:
    """Check every file of every done sample against its recorded size and sha256."""
    out = Path(out)
    _require_dataset(out)
    records, problems = read_manifest(out / MANIFEST_NAME)
    rep = VerifyReport()
    for p in problems:
        (rep.notes if p.startswith("torn last line") else rep.problems).append(p)
    latest = latest_records(records)
    samples = out / "samples"
    for sid, rec in sorted(latest.items()):
        if rec.get("status") != "done":
            continue
        rep.checked_samples += 1
        for name, f in sorted(rec.get("files", {}).items()):
            path = samples / sid / name
            rel = path.relative_to(out)
            rep.checked_files += 1
            if not path.is_file():
                rep.problems.append(f"{rel}: missing")
                continue
            size = path.stat().st_size
            if size != f["bytes"]:
                rep.problems.append(f"{rel}: {size} bytes, the manifest says {f['bytes']}")
                continue
            sha = io.sha256_file(path)
            if sha != f["sha256"]:
                rep.problems.append(f"{rel}: sha256 {sha} does not match the manifest's {f['sha256']}")
    from .psf_export import PSF_TMP_PREFIX, verify_psf

    n_psf, psf_problems = verify_psf(out)
    rep.checked_files += n_psf
    rep.problems.extend(psf_problems)
    for p in sorted(out.glob(f"{PSF_TMP_PREFIX}*")):
        rep.notes.append(f"leftover temporary PSF folder {p.relative_to(out)} (removed by the next generate)")
    if samples.is_dir():
        for p in sorted(samples.iterdir()):
            if p.name.startswith(TMP_PREFIX):
                rep.notes.append(f"leftover temporary folder {p.relative_to(out)} (removed by the next generate)")
            elif p.is_dir() and latest.get(p.name, {}).get("status") != "done":
                rep.notes.append(f"folder {p.relative_to(out)} has no done record (rendered again by the next generate)")
    return rep


def status(out: str | Path) -> dict:
    """Counts of the dataset in ``out``: per status, per split, pending, total time, mean error."""
    out = Path(out)
    _require_dataset(out)
    records, problems = read_manifest(out / MANIFEST_NAME)
    latest = latest_records(records)
    job = io.read_json(out / "job.json") if (out / "job.json").exists() else {}
    by_status = collections.Counter(r.get("status") for r in latest.values())
    by_split = collections.defaultdict(collections.Counter)
    for r in latest.values():
        by_split[r.get("split")][r.get("status")] += 1
    done = [r for r in latest.values() if r.get("status") == "done"]
    planned = job.get("samples")
    return {
        "out": str(out),
        "planned": planned,
        "done": by_status.get("done", 0),
        "failed": by_status.get("failed", 0),
        "pending": None if planned is None else planned - len(latest),
        "by_split": {k: dict(v) for k, v in sorted(by_split.items(), key=lambda kv: str(kv[0]))},
        "records": len(records),
        "sample_time_s": sum(r.get("time_s") or 0.0 for r in latest.values()),
        "mean_mc_rel_error": mean_of(done, "mc_rel_error"),
        "mean_total_rel_error": mean_of(done, "total_rel_error"),
        "bytes": sum(f["bytes"] for r in done for f in r.get("files", {}).values()),
        "failures": {r["sample_id"]: r.get("error") for r in latest.values() if r.get("status") == "failed"},
        "manifest_problems": problems,
    }


def reproduce(out: str | Path, sample_id: str, dest: str | Path | None = None) -> dict:
    """Re-render ``sample_id`` from its manifest record into ``dest`` and compare checksums.

    Returns ``{"sample_id", "dest", "identical": bool, "files": {name: "same" | "differs" | "missing"},
    "max_rel_difference": {exr name: max |a - b| / max |a|} (differing EXRs), "crop_px_matches",
    "scene_changed"}`` over the image files (``capture.json`` holds timings and is not compared).
    """
    out = Path(out)
    _require_dataset(out)
    records, _ = read_manifest(out / MANIFEST_NAME)
    rec = latest_records(records).get(sample_id)
    if rec is None:
        raise KeyError(f"sample {sample_id!r} has no record in {out / MANIFEST_NAME}")
    if rec.get("status") != "done":
        raise ValueError(f"sample {sample_id!r} is {rec.get('status')!r} ({rec.get('error')}); nothing to reproduce")
    dest = Path(dest) if dest is not None else Path(tempfile.mkdtemp(prefix=f"reproduce-{sample_id}-"))
    params = dict(rec["params"], crop={k: rec["params"]["crop"][k] for k in ("scale", "u", "v")})
    task = {"sample_id": sample_id, "source": rec["source"], "params": params, "seed": rec["seed"],
            "staging": str(dest)}
    res = run_sample(task)
    if res["status"] != "done":
        raise RuntimeError(f"reproducing {sample_id!r} failed: {res['error']}")
    tmp = Path(res["tmp_dir"])
    samples_dir = out / "samples" / sample_id
    final = dest / sample_id
    if final.exists():
        shutil.rmtree(final)
    tmp.rename(final)
    new = file_digests(final)
    cmp, max_rel = {}, {}
    for name, f in sorted(rec["files"].items()):
        if name.endswith(".json"):
            continue
        cmp[name] = "missing" if name not in new else ("same" if new[name]["sha256"] == f["sha256"] else "differs")
        if cmp[name] == "differs" and name.endswith(".exr") and (samples_dir / name).is_file():
            # how far apart: multithreaded Monte Carlo accumulation can differ in the last float bits
            a, b = io.read_exr(samples_dir / name), io.read_exr(final / name)
            max_rel[name] = max(float(np.abs(a[c] - b[c]).max() / max(float(np.abs(a[c]).max()), 1e-30))
                                for c in a if c in b and a[c].shape == b[c].shape)
    scene = Path(rec["params"]["scene"])
    scene_sha = io.sha256_file(scene) if scene.is_file() else None
    result = {"sample_id": sample_id, "dest": str(final), "identical": all(v == "same" for v in cmp.values()),
              "files": cmp, "max_rel_difference": max_rel, "crop_px_matches": res["crop_px"] == rec["params"]["crop"].get("px"),
              # a scene file edited since the record was made explains a difference
              "scene_changed": rec["params"].get("scene_sha256") not in (None, scene_sha)}
    return result
