"""The dataset-layout reader: records, crops, flips, the σ = 0.003 noise augmentation, bad input."""

import json
import shutil

import numpy as np
import pytest
import torch

from recon.data import BatchStream, CaptureDataset, DatasetError, read_manifest


def test_reads_done_records_of_a_split_last_record_wins(small_set, tmp_path):
    root = tmp_path / "d"
    shutil.copytree(small_set, root)
    recs = [json.loads(ln) for ln in (root / "manifest.jsonl").read_text().splitlines()]
    # a later record for train_0000 marks it failed: it must disappear; garbage line numbers are named
    recs.append({**recs[0], "status": "failed", "error": "test"})
    (root / "manifest.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    ds = CaptureDataset(root, "train", crop_px=32)
    assert len(ds) == 5 and "train_0000" not in [r["sample_id"] for r in ds.records]
    assert len(CaptureDataset(root, "test", crop_px=None)) == 3
    # first-seen order although train_0000's last record is the last line
    assert list(read_manifest(root))[0] == "train_0000" and read_manifest(root)["train_0000"]["status"] == "failed"
    good = (root / "manifest.jsonl").read_text()
    # a torn last line (a job killed mid-append) is ignored with a warning, as docs/ARCHITECTURE.md says
    (root / "manifest.jsonl").write_text(good + '{"sample_id": "train_00')
    with pytest.warns(UserWarning, match="torn last line 11"):
        assert len(read_manifest(root)) == 9
    # a broken line elsewhere is an error naming its line
    lines = good.splitlines()
    (root / "manifest.jsonl").write_text("\n".join(lines[:4] + ["{not json"] + lines[4:]) + "\n")
    with pytest.raises(DatasetError, match="line 5"):
        read_manifest(root)


def test_crop_flip_noise_statistics(small_set):
    clean = CaptureDataset(small_set, "train", crop_px=None, augment=False)
    ds = CaptureDataset(small_set, "train", crop_px=32, flips=True, noise_sigma=0.003, seed=5)
    resid, flips = [], set()
    for epoch in range(8):
        for i in range(len(ds)):
            it = ds.item(i, epoch)
            assert it["capture"].shape == (3, 32, 32) and it["capture"].dtype == torch.float32
            full = clean.sample(i)
            y, x = it["origin_yx"]
            cap = full.capture[y:y + 32, x:x + 32].transpose(2, 0, 1)
            gt = full.gt[y:y + 32, x:x + 32].transpose(2, 0, 1)
            g = it["gt"].numpy()
            # identify the flip from the (noise-free) ground truth, then the noise is capture - flipped crop
            for fy in (False, True):
                for fx in (False, True):
                    t = gt[:, ::-1] if fy else gt
                    t = t[:, :, ::-1] if fx else t
                    if np.array_equal(t, g):
                        flips.add((fy, fx))
                        c = cap[:, ::-1] if fy else cap
                        c = c[:, :, ::-1] if fx else c
                        resid.append(it["capture"].numpy() - c)
    assert flips == {(False, False), (False, True), (True, False), (True, True)}
    r = np.concatenate([a.ravel() for a in resid])
    assert len(resid) == 8 * len(ds)
    assert abs(r.std() - 0.003) < 0.0002 and abs(r.mean()) < 0.0002
    # deterministic in (seed, epoch, index)
    assert torch.equal(ds.item(2, 3)["capture"], ds.item(2, 3)["capture"])
    assert not torch.equal(ds.item(2, 3)["capture"], ds.item(2, 4)["capture"])


def test_batch_stream_covers_each_epoch_once(small_set):
    ds = CaptureDataset(small_set, "train", crop_px=32)
    st = BatchStream(ds, batch_size=3, seed=1)
    ids = [sid for b in range(4) for sid in st.batch(b)["sample_id"]]   # 12 = 2 epochs of 6
    assert sorted(ids[:6]) == sorted(ids[6:]) and len(set(ids[:6])) == 6
    assert ids[:6] != ids[6:]                                            # reshuffled per epoch


def test_folder_without_manifest(tmp_path):
    (tmp_path / "samples").mkdir()
    with pytest.raises(DatasetError, match="no manifest.jsonl"):
        CaptureDataset(tmp_path, "train")
    with pytest.raises(DatasetError, match="does not exist"):
        CaptureDataset(tmp_path / "nope", "train")


def test_mismatched_sizes_and_nan_and_small_images(small_set, tmp_path):
    from simcapture.io import read_exr, write_exr

    root = tmp_path / "d"
    shutil.copytree(small_set, root)
    d = root / "samples" / "train_0001"
    gt = read_exr(d / "gt_rgb.exr")["RGB"]
    write_exr(d / "gt_rgb.exr", gt[:48])
    ds = CaptureDataset(root, "train", crop_px=32)
    with pytest.raises(DatasetError, match="train_0001.*must be on the capture's grid"):
        ds.item(1, 0)
    d = root / "samples" / "train_0002"
    cap = read_exr(d / "capture_rgb.exr")["RGB"].copy()
    cap[5, 7, 1] = np.nan
    write_exr(d / "capture_rgb.exr", cap)
    with pytest.raises(DatasetError, match="capture_rgb.exr.*1 NaN"):
        ds.item(2, 0)
    with pytest.raises(DatasetError, match="smaller than the crop"):
        CaptureDataset(root, "test", crop_px=128).item(0, 0)
    with pytest.raises(DatasetError, match="no done samples in split 'val'"):
        CaptureDataset(root, "val")


@pytest.mark.parametrize("counts", [(6, 0, 3), (32, 0, 8), (20, 4, 4), (2, 1, 1)])
def test_no_source_image_in_two_splits_synthetic(counts, tmp_path):
    """Issue 15: the synthetic set cycled 7 sources over all splits (every test source was in train)."""
    from recon.synthetic import SOURCE_IMAGES, split_sources

    n_train, n_val, n_test = counts
    groups = split_sources(SOURCE_IMAGES, {"train": n_train, "val": n_val, "test": n_test}, seed=0)
    flat = [s for g in groups.values() for s in g]
    assert len(flat) == len(set(flat)) == len(SOURCE_IMAGES)       # disjoint, every source used
    assert set(groups) == {k for k, n in zip(("train", "val", "test"), counts) if n}
    if counts == (32, 0, 8):
        assert len(groups["train"]) == 6 and len(groups["test"]) == 2  # 8 sources, 4:1 (1 + 4.8 / 1 + 1.2, rounded)
    with pytest.raises(ValueError, match="disjoint"):
        split_sources(SOURCE_IMAGES[:2], {"train": 1, "val": 1, "test": 1}, 0)


def test_no_source_image_in_two_splits_written_sets(small_set, tmp_path):
    from recon.data import split_leaks
    from simcapture.dataset.plan import assign_splits

    recs = read_manifest(small_set)
    assert split_leaks(recs) == {}
    by_split = {}
    for r in recs.values():
        by_split.setdefault(r["split"], set()).add(r["source"]["sha256"])
    assert not (by_split["train"] & by_split["test"])
    # simcapture's job: per source key (13 sources x 3 repeats as in configs/dataset/recon_3mm.toml)
    keys = [f"img{i:02d}" for i in range(13)] * 3
    split = assign_splits(keys, 0.75, 0.0, 0.25, seed=7)
    fake = [{"sample_id": f"{i}", "status": "done", "split": split[k], "source": {"sha256": k}} for i, k in enumerate(keys)]
    assert split_leaks(fake) == {} and {"train", "test"} <= set(split.values())
    # and the checker sees a leak when there is one
    fake[0]["split"] = "test" if fake[0]["split"] == "train" else "train"
    assert list(split_leaks(fake)) == ["img00"]
