"""The dataset manifest: ``OUT/manifest.jsonl``, one JSON record per line, append-only.

Writing: only the job's driver process appends, one whole line per record, then ``flush`` and
``fsync``. If a write fails part-way (disk full), the file is truncated back to its previous length,
so the manifest never holds a half record written by a live job. A ``kill -9`` during the append
can still leave a torn last line: :func:`read_manifest` ignores an unparsable *last* line (and
reports it), and the next job cuts it off when it opens the manifest. An unparsable line elsewhere
is corruption and is reported by ``verify``.

Reading: the **last record of a sample_id wins** (a redone sample simply appends a new record).

A record (docs/ARCHITECTURE.md "Dataset layout")::

    sample_id, index, split, status ("done" | "failed"), error (reason or null),
    source {path, bytes, sha256}, params {method, scene, scene_sha256, lens, defines, overrides,
    crop {scale, u, v, px: [x0, y0, w, h]}, film_aspect, min_size_px, repeat}, seed,
    files {name: {bytes, sha256}}, data_sha256 (over the image files), mc_rel_error, total_rel_error
    (the capture's error budget total; absent in older manifests),
    time_s, render_time_s, load_time_s, finished_utc, config_sha256, schema,
    attempts (tries it took; 1 unless a Ray worker or node was lost), retries (why earlier tries were
    lost; only when there were any)

``attempts`` and ``retries`` are newer than the first manifests: a record without them reads as one
attempt (``record.get("attempts", 1)``); no reader needs them.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

__all__ = ["files_have_recorded_sizes", "mean_of", "MANIFEST_NAME", "SCHEMA_VERSION", "TIMING_KEYS", "Manifest", "read_manifest", "latest_records",
           "comparable_record"]

MANIFEST_NAME = "manifest.jsonl"
SCHEMA_VERSION = 1
#: Record keys that depend on when and where a sample ran (and how often its worker was lost), not on what it is.
TIMING_KEYS = ("time_s", "render_time_s", "load_time_s", "finished_utc", "worker", "attempts", "retries")


class Manifest:
    """Append-only JSONL writer (single writer: the job's driver)."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self._fh = open(self.path, "ab")
        # A torn last line (a kill during an append) is an incomplete record of a sample that has
        # no complete one yet (it is rendered again): cut it off, so every line stays a whole record.
        size = self._fh.tell()
        if size > 0:
            with open(self.path, "rb") as rf:
                rf.seek(max(0, size - (1 << 20)))
                tail = rf.read()
            if not tail.endswith(b"\n"):
                cut = tail.rfind(b"\n")
                keep = size - len(tail) + cut + 1 if cut >= 0 else (0 if size <= len(tail) else size)
                self._fh.truncate(keep)
                self._fh.seek(keep)
                os.fsync(self._fh.fileno())

    def _append_bytes(self, data: bytes) -> None:
        start = self._fh.tell()
        try:
            self._fh.write(data)
            self._fh.flush()
            os.fsync(self._fh.fileno())
        except OSError:
            # Keep the manifest consistent: drop whatever part of this record reached the file.
            try:
                self._fh.truncate(start)
                self._fh.seek(start)
                os.fsync(self._fh.fileno())
            except OSError:
                pass
            raise

    def append(self, record: dict) -> None:
        line = json.dumps(record, sort_keys=True, allow_nan=False, separators=(",", ":")) + "\n"
        self._append_bytes(line.encode())

    def close(self) -> None:
        self._fh.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def read_manifest(path: str | os.PathLike) -> tuple[list[dict], list[str]]:
    """All records in file order and a list of problems (unparsable lines, with line numbers).

    A missing manifest reads as empty. An unparsable last line (torn by a kill) is reported as a
    note with the prefix ``"torn last line"`` and otherwise ignored.
    """
    path = Path(path)
    if not path.exists():
        return [], []
    lines = path.read_bytes().split(b"\n")
    records, problems = [], []
    last = max((i for i, ln in enumerate(lines) if ln.strip()), default=-1)
    for i, ln in enumerate(lines):
        if not ln.strip():
            continue
        try:
            rec = json.loads(ln)
            if not isinstance(rec, dict) or "sample_id" not in rec:
                raise ValueError("not a sample record")
        except ValueError as exc:
            kind = "torn last line" if i == last else "corrupt line"
            problems.append(f"{kind} {i + 1} of {path}: {exc}")
            continue
        records.append(rec)
    return records, problems


def latest_records(records: list[dict]) -> dict[str, dict]:
    """``{sample_id: record}`` keeping the last record of each sample."""
    out: dict[str, dict] = {}
    for rec in records:
        out[rec["sample_id"]] = rec
    return out


def mean_of(records: list[dict], key: str) -> float | None:
    """Mean of a numeric field over the records that have it (None when none has: older manifests)."""
    vals = [r[key] for r in records if isinstance(r.get(key), (int, float))]
    return sum(vals) / len(vals) if vals else None


def comparable_record(record: dict) -> dict:
    """A record without what depends on timing: :data:`TIMING_KEYS` and the checksum of
    ``capture.json`` (its content includes per-band timings). Two runs of one config, with any
    executor or worker count, give equal comparable records; the image files' checksums stay in.
    """
    out = {k: v for k, v in record.items() if k not in TIMING_KEYS}
    if "files" in out:
        out["files"] = {n: f for n, f in out["files"].items() if not n.endswith(".json")}
    return out


def files_have_recorded_sizes(folder: Path, files: dict) -> bool:
    """Whether every file of a record exists in ``folder`` with its recorded size (a quick check on
    resume; ``verify`` re-hashes). An empty file list is never complete."""
    for name, f in files.items():
        try:
            if (Path(folder) / name).stat().st_size != f["bytes"]:
                return False
        except OSError:
            return False
    return bool(files)
