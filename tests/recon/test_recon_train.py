"""Training: exact resume after interruption, logs, architecture checks on checkpoints, configs."""

import pytest
import torch

from recon.checkpoint import CheckpointError, load_generator
from recon.config import config_from_dict, load_config
from recon.train import train


def _cfg(root, out, method="unet", steps=4, **extra):
    d = {"method": method,
         "run": {"name": f"t_{method}", "out_dir": str(out), "steps": steps, "log_every": 1, "val_every": 2,
                 "ckpt_every": 2, "progress": False, "seed": 3, "val_max_samples": 1, "num_threads": 1},
         "data": {"root": str(root), "crop_px": 32, "batch_size": 2, "val_split": "test"},
         "generator": {"base_channels": 4, "depth": 3, "dropout": 0.5, "n_dropout": 1},
         "critic": {"base_channels": 4, "n_layers": 2},
         "loss": {"unet": {"l1": 1.0}, "pix2pix": {"l1": 100.0},
                  "gan": {"l1": 1.0, "perceptual": 1.0, "n_critic": 2}}[method],
         "optim": {"lr": 1e-3, "decay_start": 2}}
    for k, v in extra.items():
        d[k] = {**d.get(k, {}), **v}
    return config_from_dict(d)


@pytest.mark.parametrize("method", ["unet", "gan", "pix2pix"])
def test_resume_is_exact(small_set, tmp_path, method):
    straight = train(_cfg(small_set, tmp_path / "a", method))
    # interrupted after 3 of 4 steps (last checkpoint at step 2), then rerun: resumes from step 2
    train(_cfg(small_set, tmp_path / "b", method), stop_after=3)
    resumed = train(_cfg(small_set, tmp_path / "b", method))
    assert straight["step"] == resumed["step"] == 4
    for name in ("G", "D"):
        a, b = getattr(straight["trainer"], name), getattr(resumed["trainer"], name)
        if a is None:
            continue
        for (k, p), (_, q) in zip(a.state_dict().items(), b.state_dict().items()):
            assert torch.equal(p, q), (name, k)
    la = (tmp_path / "a" / "loss.csv").read_text()
    lb = (tmp_path / "b" / "loss.csv").read_text()
    strip = lambda s: [ln.split(",", 2)[0] + "," + ln.split(",", 2)[2].split(",", 1)[1] for ln in s.splitlines()[1:]]  # noqa: E731
    assert strip(la) == strip(lb)           # same steps and losses (time column differs)
    assert len((tmp_path / "a" / "val.csv").read_text().splitlines()) == 1 + 2


def test_checkpoint_from_another_architecture(small_set, tmp_path):
    train(_cfg(small_set, tmp_path / "r", steps=2))
    bigger = _cfg(small_set, tmp_path / "r", steps=4, generator={"base_channels": 8})
    with pytest.raises(CheckpointError, match="another architecture.*base_channels"):
        train(bigger)
    # a state dict that does not fit the architecture it claims
    ck = torch.load(tmp_path / "r" / "checkpoints" / "last.pt", weights_only=True)
    ck["arch"]["generator"]["depth"] = 4
    torch.save(ck, tmp_path / "lying.pt")
    with pytest.raises(CheckpointError, match="generator weights do not fit"):
        load_generator(tmp_path / "lying.pt")
    torch.save({"some": "thing"}, tmp_path / "foreign.pt")
    with pytest.raises(CheckpointError, match="not a recon checkpoint"):
        load_generator(tmp_path / "foreign.pt")
    (tmp_path / "junk.pt").write_bytes(b"\x00garbage")
    with pytest.raises(CheckpointError, match="cannot be read"):
        load_generator(tmp_path / "junk.pt")


def test_config_errors(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text('method = "unet"\n[run]\nstepz = 3\n')
    with pytest.raises(ValueError, match=r"unknown key\(s\) \['stepz'\] in \[run\]"):
        load_config(p)
    p.write_text('method = "unet"\n[loss]\nl1 = 0.0\n')
    with pytest.raises(ValueError, match="content loss"):
        load_config(p)
    p.write_text('method = "unet"\n[loss]\nl1 = 1.0\n[data]\ncrop_px = 100\n')
    with pytest.raises(ValueError, match="multiple of 2\\*\\*generator.depth"):
        load_config(p)


def test_paper_configs_parse():
    from pathlib import Path

    import recon

    d = Path(recon.__file__).parent / "configs"
    cfgs = {p.stem: load_config(p) for p in d.glob("*.toml")}
    assert {"unet_l1", "pix2pix", "paper_gan", "paper_gan_multilayer"} <= set(cfgs)
    g = cfgs["paper_gan"]
    assert g.method == "gan" and g.loss.gp_weight == 10 and g.loss.n_critic == 5 and g.loss.perceptual == 10
    assert g.generator.base_channels == 64 and g.generator.depth == 6 and g.data.noise_sigma == 0.003
    assert cfgs["paper_gan_multilayer"].loss.perceptual_layers == ("conv1_2", "conv2_2", "conv3_3", "conv4_3")
    assert cfgs["pix2pix"].critic.conditional and cfgs["pix2pix"].loss.l1 == 100
