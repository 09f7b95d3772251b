"""End to end with the real simulator (simcapture.render.CaptureSession, method trace) at a tiny size."""

from __future__ import annotations

import json

import numpy as np
import pytest

from simcapture import io
from simcapture.dataset import comparable_record, generate, latest_records, read_manifest, reproduce, verify

from .conftest import write_config

pytest.importorskip("mitsuba")
TRACE = dict(method="trace", lens="peng2019_3mm_folded", width=32, height=24, spp=4,
             extra_defines={"gt_spp": "4", "batches": "2"}, variations=False)


def _flat(d, prefix=""):
    if isinstance(d, dict):
        out = {}
        for k, v in d.items():
            out.update(_flat(v, f"{prefix}{k}."))
        return out
    return {prefix.rstrip("."): d}


def _diff(a: dict, b: dict, out_a=None, out_b=None) -> str:
    """Which fields of which samples differ, and where their capture.json differ (minus timings)."""
    out = []
    for k in sorted(set(a) | set(b)):
        ra, rb = a.get(k, {}), b.get(k, {})
        fields = [f for f in sorted(set(ra) | set(rb)) if ra.get(f) != rb.get(f)]
        out += [f"{k}.{f}: {str(ra.get(f))[:200]} != {str(rb.get(f))[:200]}" for f in fields]
        if fields and out_a is not None:
            ja, jb = (_flat(json.loads((o / "samples" / k / "capture.json").read_text())) for o in (out_a, out_b))
            keys = [x for x in sorted(set(ja) | set(jb)) if ja.get(x) != jb.get(x)
                    and not any(t in x for t in ("time", "out_dir", "files.", "codegen"))]
            out += [f"  capture.json {x}: {str(ja.get(x))[:120]} != {str(jb.get(x))[:120]}" for x in keys[:30]]
    return "\n".join(out)


def _comparable(out):
    return {k: comparable_record(v) for k, v in sorted(latest_records(read_manifest(out / "manifest.jsonl")[0]).items())}


def test_trace_dataset_serial_vs_pool_identical(tmp_path, image_dir):
    cfg = write_config(tmp_path / "c.toml", sources=[str(image_dir)], out=str(tmp_path / "serial"), **TRACE)
    s1 = generate(cfg, workers=1, progress=False)
    s2 = generate(cfg, out=tmp_path / "pool", workers=2, progress=False)
    assert (s1.done, s1.failed, s2.done, s2.failed) == (4, 0, 4, 0), s1.failures
    a, b = _comparable(tmp_path / "serial"), _comparable(tmp_path / "pool")
    assert a == b, _diff(a, b, tmp_path / "serial", tmp_path / "pool")   # bit-identical whatever the worker count
    assert verify(tmp_path / "pool").ok
    rec = next(iter(a.values()))
    # the record carries the simulator's error estimate and the session's parameters
    assert 0 < rec["mc_rel_error"] < 1
    assert rec["params"]["defines"]["resolution"] == "32x24" and rec["params"]["method"] == "trace"
    sample = tmp_path / "pool" / "samples" / rec["sample_id"]
    cap = json.loads((sample / "capture.json").read_text())
    assert cap["method"] == "trace" and cap["seed"] == rec["seed"] and cap["out_dir"] == str(sample)
    assert cap["sensor"]["iso"] == rec["params"]["overrides"]["iso"]
    raw = io.read_exr(sample / "capture_raw.exr")["raw"]
    gt = io.read_exr(sample / "gt_rgb.exr")["RGB"]
    assert raw.shape == (24, 32) and gt.shape == (24, 32, 3) and np.isfinite(gt).all() and gt.max() > 0
    # one session per worker: the scene is loaded once per process, not per sample
    loads = [r["load_time_s"] for r in latest_records(read_manifest(tmp_path / "serial" / "manifest.jsonl")[0]).values()]
    assert sum(t > 0 for t in loads) == 1
    res = reproduce(tmp_path / "serial", rec["sample_id"], tmp_path / "rep")
    assert res["identical"], res


def test_bad_render_define_stops_the_job_without_failing_samples(tmp_path, image_dir):
    cfg = write_config(tmp_path / "c.toml", sources=[str(image_dir)], out=str(tmp_path / "o"),
                       **dict(TRACE, extra_defines={"bogus_param": "1"}))
    summary = generate(cfg, workers=1, progress=False)
    assert summary.fatal and "could not be created" in summary.fatal and "bogus_param" in summary.fatal
    assert read_manifest(tmp_path / "o" / "manifest.jsonl")[0] == []       # nothing recorded as failed
    assert summary.pending == 4


def test_roll_variation_is_refused_for_trace(tmp_path, image_dir):
    from simcapture.dataset import ConfigError

    cfg = write_config(tmp_path / "c.toml", sources=[str(image_dir)], out=str(tmp_path / "o"), **dict(TRACE, variations=True))
    with pytest.raises(ConfigError, match="variations.rotation_deg: the trace/fast renderers have no display roll"):
        generate(cfg, workers=1, progress=False)
