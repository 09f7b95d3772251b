"""The released network to the letter (issue 15): parameter counts of the paper U-Net and critic
against a count rebuilt from the released code's layer list (carried below, transcribed from
qilinsun/LearnedLargeFOV ``Train/models/networks.py``), the critic's patch map and initialisation,
the released perceptual loss (features, normalisation, Gram), the random-VGG refusal, the
critic-batch modes and the released SSIM window."""

import numpy as np
import pytest
import torch
from torch import nn

from recon.config import config_from_dict
from recon.models import PaperUNetGenerator, PerceptualLoss, build_critic, gram_matrix, gram_matrix_batch

NGF, NDF = 64, 64

# UnetGenerator(input_nc=3, output_nc=3, ngf=64, norm=instance(affine=False), use_dropout=True):
# UnetSkipConnectionBlock(outer_nc, inner_nc, ...) built innermost first. Registered layers of each
# block's nn.Sequential (the unused locals ``flat``/``conv_upsample``/``downconv`` of the innermost
# and outermost blocks are not registered); ``use_bias`` is True for instance norm.
# (kind, in, out, kernel, bias)
RELEASED_G = {
    "innermost (512, 512)": [("prelu",), ("conv", 512, 512, 4, True), ("conv", 512, 512, 3, True)],
    "block (512, 512), dropout": [("prelu",), ("conv", 512, 512, 4, True), ("conv", 1024, 512, 3, True)],
    "block (256, 512)": [("prelu",), ("conv", 256, 512, 4, True), ("conv", 1024, 256, 3, True)],
    "block (128, 256)": [("prelu",), ("conv", 128, 256, 4, True), ("conv", 512, 128, 3, True)],
    "block (64, 128)": [("prelu",), ("conv", 64, 128, 4, True), ("conv", 256, 64, 3, True)],
    "outermost (3, 64)": [("prelu",), ("conv", 3, 64, 3, True), ("conv", 64, 64, 4, True),
                          ("conv", 128, 64, 3, True), ("conv", 64, 3, 3, True)],
}
# NLayerDiscriminator(input_nc=3, ndf=64, n_layers=3, norm=instance): kw 4, padw 2
RELEASED_D = [("conv", 3, 64, 4, True), ("conv", 64, 128, 4, True), ("conv", 128, 256, 4, True),
              ("conv", 256, 512, 4, True), ("conv", 512, 1, 4, True)]


def _count(layers):
    n = 0
    for layer in layers:
        if layer[0] == "prelu":
            n += 1                      # nn.PReLU(): one shared slope
        else:
            _, cin, cout, k, bias = layer
            n += cin * cout * k * k + (cout if bias else 0)
    return n


def _params(m):
    return sum(p.numel() for p in m.parameters())


def test_paper_unet_parameter_count_equals_the_released_layer_list():
    want = sum(_count(v) for v in RELEASED_G.values())
    assert want == 21_461_897
    g = PaperUNetGenerator()
    assert _params(g) == want
    convs = [m for m in g.modules() if isinstance(m, nn.Conv2d)]
    assert len(convs) == sum(len([x for x in v if x[0] == "conv"]) for v in RELEASED_G.values())
    assert sum(isinstance(m, nn.PReLU) for m in g.modules()) == 6          # one per block
    assert sum(isinstance(m, nn.Dropout) and m.p == 0.5 for m in g.modules()) == 1
    assert all(not m.affine for m in g.modules() if isinstance(m, nn.InstanceNorm2d))
    assert sum(c.stride == (2, 2) for c in convs) == 6 and g.conv1.kernel_size == (3, 3) and g.conv1.stride == (1, 1)
    # the innermost down conv is followed by instance norm: its output has zero mean per channel
    x = torch.rand(1, 3, 128, 128) * 2 - 1
    inner = g.inner
    while inner.sub is not None:
        inner = inner.sub
    with torch.no_grad():
        h = inner.norm(inner.down(inner.prelu(torch.randn(1, 512, 4, 4))))
    assert h.mean(dim=(2, 3)).abs().max() < 1e-5
    g.eval()
    with torch.no_grad():
        y = g(x)
    assert y.shape == x.shape and y.abs().max() <= 1.0
    with pytest.raises(ValueError, match="2x2 map"):
        g(torch.zeros(1, 3, 64, 64))


def test_paper_unet_inference_dropout_as_released():
    torch.manual_seed(0)
    g = PaperUNetGenerator(inference_dropout=True).eval()
    x = torch.rand(1, 3, 128, 128) * 2 - 1
    with torch.no_grad():
        assert not torch.equal(g(x), g(x))      # dropout stays on, as in the released test script
        g2 = PaperUNetGenerator().eval()
        assert torch.equal(g2(x), g2(x))        # ours: eval() turns it off


def test_paper_critic_count_patch_map_and_init():
    d = build_critic("paper")
    assert _params(d) == _count(RELEASED_D) == 2_764_737
    assert d(torch.zeros(1, 3, 512, 512)).shape[-2:] == (67, 67)
    assert build_critic("ours")(torch.zeros(1, 3, 512, 512)).shape[-2:] == (62, 62)
    w = torch.cat([m.weight.detach().flatten() for m in d.modules() if isinstance(m, nn.Conv2d)])
    assert abs(float(w.std()) - 0.02) < 5e-4 and abs(float(w.mean())) < 5e-4
    assert all(float(m.bias.detach().abs().max()) == 0 for m in d.modules() if isinstance(m, nn.Conv2d))
    assert not d.config["conditional"]


def test_paper_perceptual_loss_features_normalisation_gram():
    torch.manual_seed(0)
    x = torch.rand(8, 3, 32, 32) * 2 - 1
    y = torch.rand(8, 3, 32, 32) * 2 - 1
    paper = PerceptualLoss(variant="paper", gram_weight=1.0)
    assert len(paper.vgg.features) == 15                      # features[0..14]: conv3_3, no ReLU after
    assert isinstance(paper.vgg.features[14], nn.Conv2d) and not paper.vgg.normalize
    f = paper.vgg.features(x)                                  # the raw [-1, 1] input goes in
    assert (f < 0).any()                                       # pre-ReLU features have negative values
    want = torch.mean((f - paper.vgg.features(y)) ** 2)
    gx, gy = gram_matrix_batch(f), gram_matrix_batch(paper.vgg.features(y))
    assert gx.shape == (8 * 256, 8 * 256)
    want = want + torch.mean((gx - gy) ** 2)
    assert torch.allclose(paper(x, y), want, rtol=1e-5)
    # the batch Gram's per-sample blocks are the per-sample Gram / N
    assert torch.allclose(gx[:256, :256], gram_matrix(f)[0] / 8, rtol=1e-5)


def _cfg(tmp_path, **loss):
    return config_from_dict({
        "method": "gan", "run": {"out_dir": str(tmp_path / "r"), "steps": 2, "progress": False, "num_threads": 1},
        "data": {"root": str(tmp_path), "crop_px": 128, "batch_size": 2},
        "generator": {"arch": "paper"}, "critic": {"arch": "paper"},
        "loss": {"perceptual": 10.0, "perceptual_variant": "paper", **loss}})


def test_paper_config_refuses_random_vgg(tmp_path):
    from pathlib import Path

    import recon
    from recon.config import load_config
    from recon.train import Trainer

    with pytest.raises(ValueError, match="--allow-random-vgg"):
        Trainer(_cfg(tmp_path))
    cfg = load_config(Path(recon.__file__).parent / "configs" / "paper_gan.toml")
    assert (cfg.generator.arch, cfg.critic.arch, cfg.loss.perceptual_variant, cfg.loss.critic_batches) == \
        ("paper", "paper", "paper", "shared")
    with pytest.raises(ValueError, match="--allow-random-vgg"):
        Trainer(cfg)


@pytest.mark.parametrize("mode,batches", [("shared", 1), ("fresh", 6)])
def test_critic_batches_per_generator_step(small_set, tmp_path, mode, batches):
    from recon.train import Trainer

    cfg = config_from_dict({
        "method": "gan", "run": {"out_dir": str(tmp_path / "r"), "steps": 2, "progress": False, "num_threads": 1},
        "data": {"root": str(small_set), "crop_px": 32, "batch_size": 2, "val_split": "test"},
        "generator": {"base_channels": 4, "depth": 2, "dropout": 0.0}, "critic": {"base_channels": 4},
        "loss": {"l1": 1.0, "n_critic": 5, "critic_batches": mode}})
    tr = Trainer(cfg)
    tr.train_step()
    assert tr.batches_drawn == batches


def test_released_ssim_window():
    """ssim_*_gauss uses an 11x11 Gaussian window, σ 1.5, population covariance (the released metric)."""
    from scipy import ndimage

    from recon.metrics import image_metrics

    rng = np.random.default_rng(0)
    gt = ndimage.gaussian_filter(rng.random((48, 48, 3)), (1.5, 1.5, 0))
    est = np.clip(gt + 0.05 * rng.standard_normal(gt.shape), 0, 1)

    def released(a, b):            # Train/util/metrics.py SSIM, per channel, valid region
        x = np.arange(11) - 5
        g = np.exp(-x**2 / (2 * 1.5**2))
        w = np.outer(g, g) / np.outer(g, g).sum()
        f = lambda z: ndimage.correlate(z, w, mode="reflect")  # noqa: E731
        vals = []
        for c in range(3):
            p, q = a[..., c], b[..., c]
            m1, m2 = f(p), f(q)
            s1, s2, s12 = f(p * p) - m1**2, f(q * q) - m2**2, f(p * q) - m1 * m2
            s = ((2 * m1 * m2 + 1e-4) * (2 * s12 + 9e-4)) / ((m1**2 + m2**2 + 1e-4) * (s1 + s2 + 9e-4))
            vals.append(s[5:-5, 5:-5].mean())
        return float(np.mean(vals))

    m = image_metrics(est, gt)
    assert abs(m["ssim_linear_gauss"] - released(est, gt)) < 2e-3
    assert abs(m["ssim_linear"] - m["ssim_linear_gauss"]) > 1e-3       # the two windows differ
