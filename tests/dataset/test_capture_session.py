"""End to end with the real simulator (simcapture.render.CaptureSession, method trace) at a tiny size."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from simcapture import io
from simcapture.dataset import comparable_record, generate, latest_records, read_manifest, reproduce, verify

from .conftest import write_config

REPO = Path(__file__).resolve().parents[2]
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


def assert_same_trace_dataset(out_a, out_b) -> None:
    """Records identical, file checksums included (the renderer's per-pixel sums are deterministic:
    float64 on the host, no atomic float adds), apart from timings."""
    a, b = _comparable(out_a), _comparable(out_b)
    assert a == b, _diff(a, b, out_a, out_b)


def test_trace_dataset_serial_vs_pool_identical(tmp_path, image_dir):
    cfg = write_config(tmp_path / "c.toml", sources=[str(image_dir)], out=str(tmp_path / "serial"), **TRACE)
    s1 = generate(cfg, workers=1, progress=False)
    s2 = generate(cfg, out=tmp_path / "pool", workers=2, progress=False)
    assert (s1.done, s1.failed, s2.done, s2.failed) == (4, 0, 4, 0), s1.failures
    assert_same_trace_dataset(tmp_path / "serial", tmp_path / "pool")
    a = _comparable(tmp_path / "serial")
    assert verify(tmp_path / "pool").ok
    rec = next(iter(a.values()))
    # the record carries the simulator's error estimate and the session's parameters
    assert 0 < rec["mc_rel_error"] < 1
    cap0 = json.loads((tmp_path / "serial" / "samples" / rec["sample_id"] / "capture.json").read_text())
    assert rec["total_rel_error"] == cap0["total_rel_error"] >= rec["mc_rel_error"]  # the budget's total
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


def test_pose_and_noise_reach_the_session_as_scene_parameters(tmp_path, image_dir):
    """For trace, the drawn pose offsets become absolute scene parameters (scene value + offset)."""
    from simcapture.dataset.config import load_config
    from simcapture.dataset.job import resolve_config
    from simcapture.dataset.plan import plan_samples
    from simcapture.dataset.sources import discover_sources
    from simcapture.render.params import read_defaults

    cfg = resolve_config(load_config(write_config(tmp_path / "c.toml", sources=[str(image_dir)], out="o",
                                                  **dict(TRACE, variations=True))), base=REPO)
    cfg = dataclasses.replace(cfg, sensor=dataclasses.replace(cfg.sensor, noise=False))
    specs = plan_samples(cfg, discover_sources(cfg.sources.images))
    scene = read_defaults(REPO / "scenes" / "lcd.xml")
    for s in specs:
        d, v = s.params["defines"], s.params["variation"]
        assert float(d["display_x"]) == pytest.approx(float(scene.get("display_x", 0)) + v["display_shift_mm"][0])
        assert float(d["display_distance"]) == pytest.approx(float(scene["display_distance"]) + v["display_distance_offset_mm"])
        assert float(d["display_roll"]) == pytest.approx(v["display_rotation_deg"])
        assert d["noise"] == "none"
        assert set(s.params["overrides"]) == {"exposure_s", "iso"}
    assert len({s.session_key for s in specs}) == len(specs)          # one session per posed sample
