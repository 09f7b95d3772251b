"""Training streams from disk: memory bounded by the batch, not the set (issue 15), measured as the
growth of the resident set (sampled after every batch, its maximum against the value after the
first batch) of a process that draws every frame of a set larger than the budget once; the
frame cache (what training used before) grows with the set. Also the DataLoader stream equals the
in-process batches (workers or not) and DDP (gloo, world size 2, CPU) equals one process."""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch

N_FRAMES, SIZE = 48, 256            # 48 pairs x 2 x 256² x 3 x 4 B = 72 MiB of float32 frames
BUDGET_MB = 16.0


def _write_set(root: Path, n: int, size: int, seed: int = 0) -> Path:
    from simcapture.io import write_exr

    rng = np.random.default_rng(seed)
    recs = []
    for i in range(n):
        sid = f"s{i:04d}"
        d = root / "samples" / sid
        for name in ("capture_rgb.exr", "gt_rgb.exr"):
            write_exr(d / name, rng.random((size, size, 3), dtype=np.float32))
        recs.append({"sample_id": sid, "split": "train", "status": "done", "source": {"sha256": sid}})
    (root / "manifest.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    return root


@pytest.fixture(scope="module")
def big_set(tmp_path_factory):
    return _write_set(tmp_path_factory.mktemp("stream"), N_FRAMES, SIZE)


_PROBE = textwrap.dedent("""
    import os, sys, json, torch
    torch.set_num_threads(1)
    page = os.sysconf("SC_PAGE_SIZE")
    def rss_mb():   # resident set now (ru_maxrss would also hold import-time transients)
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * page / 2**20
    from recon.data import BatchStream, CaptureDataset, stream_loader
    root, cache, workers = sys.argv[1], sys.argv[2] == "1", int(sys.argv[3])
    ds = CaptureDataset(root, "train", crop_px=64, cache=cache, noise_sigma=0.0)
    stream = BatchStream(ds, batch_size=4, seed=0)
    it = iter(stream_loader(stream, 0, workers=workers, prefetch=2)) if not cache else None
    get = (lambda b: next(it)) if it is not None else stream.batch
    get(0)
    rss0 = rss_mb()
    n = len(ds) // 4
    peak = rss0
    for b in range(1, n):
        get(b)
        peak = max(peak, rss_mb())
    print(json.dumps({"growth_mb": peak - rss0, "batches": n}))
""")


def _growth(root, cache, workers=0):
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2]) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    out = subprocess.run([sys.executable, "-c", _PROBE, str(root), "1" if cache else "0", str(workers)],
                         capture_output=True, text=True, env=env, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout.strip().splitlines()[-1])["growth_mb"]


def test_streaming_memory_is_bounded_by_the_batch_not_the_set(big_set):
    set_mb = N_FRAMES * 2 * SIZE * SIZE * 3 * 4 / 2**20
    assert set_mb > 3 * BUDGET_MB
    stream = _growth(big_set, cache=False)
    cached = _growth(big_set, cache=True)
    print(f"set {set_mb:.1f} MB: resident-set growth streaming {stream:.1f} MB, frame cache {cached:.1f} MB")
    assert stream < BUDGET_MB, stream
    assert cached > 0.8 * set_mb, cached        # the probe sees the cache: the measurement can fail


def test_loader_batches_equal_the_stream_and_resume_midway(small_set):
    from recon.data import BatchStream, CaptureDataset, stream_loader

    ds = CaptureDataset(small_set, "train", crop_px=32, cache=False, seed=3)
    stream = BatchStream(ds, batch_size=4, seed=1)
    want = [stream.batch(b) for b in range(5)]
    for workers in (0, 2):
        it = iter(stream_loader(stream, 2, workers=workers))
        for b in range(2, 5):
            got = next(it)
            assert got["sample_id"] == want[b]["sample_id"]
            assert torch.equal(got["capture"], want[b]["capture"]) and torch.equal(got["gt"], want[b]["gt"])
    # world 2: the ranks' shares concatenated are the global batch
    parts = [next(iter(stream_loader(stream, 3, rank=r, world=2))) for r in (0, 1)]
    assert parts[0]["sample_id"] + parts[1]["sample_id"] == want[3]["sample_id"]


_DDP = textwrap.dedent("""
    import json, os, sys, torch
    from recon.config import config_from_dict
    from recon.train import train
    root, out = sys.argv[1], sys.argv[2]
    cfg = config_from_dict({"method": "unet",
        "run": {"out_dir": out, "steps": 3, "progress": False, "num_threads": 1, "seed": 0, "device": "cpu",
                "val_every": 1000, "ckpt_every": 3, "log_every": 1},
        "data": {"root": root, "crop_px": 32, "batch_size": 4, "val_split": "test"},
        "generator": {"base_channels": 4, "depth": 2, "dropout": 0.0, "zero_init_output": False},
        "loss": {"l1": 1.0}, "optim": {"lr": 1e-2}})
    res = train(cfg)
    tr = res["trainer"]
    torch.save(tr.G.state_dict(), os.path.join(out, f"G_rank{tr.rank}.pt"))
""")


def test_ddp_gloo_world_2_equals_one_process(small_set, tmp_path):
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2]) + os.pathsep + os.environ.get("PYTHONPATH", ""),
           "OMP_NUM_THREADS": "1"}
    one = subprocess.run([sys.executable, "-c", _DDP, str(small_set), str(tmp_path / "one")], env=env,
                         capture_output=True, text=True, timeout=300)
    assert one.returncode == 0, one.stderr[-2000:]
    two = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2",
                          "--no-python", sys.executable, "-c", _DDP, str(small_set), str(tmp_path / "two")],
                         env=env, capture_output=True, text=True, timeout=300)
    assert two.returncode == 0, (two.stdout[-2000:], two.stderr[-3000:])
    g1 = torch.load(tmp_path / "one" / "G_rank0.pt")
    g20, g21 = (torch.load(tmp_path / "two" / f"G_rank{r}.pt") for r in (0, 1))
    for k in g1:
        assert torch.allclose(g20[k], g21[k], atol=0), k                   # ranks in sync
        assert torch.allclose(g1[k], g20[k], atol=1e-5, rtol=1e-4), k      # = one process, batch 4
    assert (tmp_path / "two" / "checkpoints" / "last.pt").is_file()            # rank 0 wrote it
    init = torch.load(tmp_path / "two" / "checkpoints" / "last.pt", weights_only=False)["step"]
    assert init == 3


def test_amp_bf16_on_cpu_trains(small_set, tmp_path):
    from recon.config import config_from_dict
    from recon.train import Trainer

    cfg = config_from_dict({"method": "unet", "run": {"out_dir": str(tmp_path), "steps": 2, "progress": False,
                                                      "num_threads": 1, "amp": "bf16", "device": "cpu"},
                            "data": {"root": str(small_set), "crop_px": 32, "batch_size": 2, "val_split": "test"},
                            "generator": {"base_channels": 4, "depth": 2, "dropout": 0.0, "zero_init_output": False},
                            "loss": {"l1": 1.0}})
    tr = Trainer(cfg)
    before = {k: v.clone() for k, v in tr.G.state_dict().items()}
    logs = tr.train_step()
    assert np.isfinite(logs["loss_g"]) and any(not torch.equal(before[k], v) for k, v in tr.G.state_dict().items())
    with pytest.raises(ValueError, match="fp16"):
        Trainer(config_from_dict({**cfg.to_dict(), "run": {**cfg.to_dict()["run"], "amp": "fp16"}}))
