"""Networks: the paper's U-Net layout, PatchGAN critic, VGG19 key format, perceptual and WGAN-GP losses."""

import pytest
import torch
from torch import nn

from recon.models import (MULTI_LAYERS, PatchCritic, PerceptualLoss, UNetGenerator, VGG19_CONV_INDICES,
                          VGG19Features, VGGWeightsWarning, gradient_penalty, gram_matrix)


def test_paper_unet_layout():
    g = UNetGenerator()
    downs = [m for m in g.downs.modules() if isinstance(m, nn.Conv2d)]
    assert [(c.out_channels, c.kernel_size, c.stride) for c in downs] == \
        [(c, (4, 4), (2, 2)) for c in (64, 128, 256, 512, 512, 512)]
    ups = [m for m in g.ups.modules() if isinstance(m, nn.Conv2d)]
    assert all(c.kernel_size == (3, 3) and c.stride == (1, 1) for c in ups)
    assert sum(isinstance(m, nn.Upsample) and m.mode == "nearest" for m in g.modules()) == 6
    assert sum(isinstance(m, nn.Dropout) and m.p == 0.5 for m in g.modules()) == 2
    assert sum(isinstance(m, nn.InstanceNorm2d) for m in g.modules()) == 4 + 5
    assert any(isinstance(m, nn.PReLU) for m in g.modules())
    # starts as the identity (zeroed last conv) and clamps the residual output to [-1, 1]
    x = torch.rand(1, 3, 128, 128) * 2 - 1
    with torch.no_grad():
        assert torch.equal(g.eval()(x), x)
        g.final[1].bias.fill_(5.0)            # tanh -> ~1: x + 1 clipped at 1
        assert torch.allclose(g(x), torch.clamp(x + torch.tanh(torch.tensor(5.0)), -1, 1))


def test_unet_sizes_and_padding():
    g = UNetGenerator(base_channels=8, depth=3)
    with pytest.raises(ValueError, match="multiples of 8"):
        g(torch.zeros(1, 3, 20, 24))
    y = g.forward_padded(torch.zeros(1, 3, 20, 27))
    assert y.shape == (1, 3, 20, 27)


def test_patch_critic():
    c = PatchCritic()
    assert c(torch.zeros(2, 3, 128, 128)).shape == (2, 1, 14, 14)     # pix2pix 70x70 PatchGAN map
    cc = PatchCritic(base_channels=8, conditional=True)
    assert cc(torch.zeros(1, 3, 64, 64), torch.zeros(1, 3, 64, 64)).shape[1] == 1
    with pytest.raises(ValueError, match="batch norm"):
        PatchCritic(norm="batch")


def test_vgg19_state_dict_format(tmp_path):
    with pytest.warns(VGGWeightsWarning):
        v = VGG19Features(("conv3_3",), seed=1)
    sd = {f"features.{k}": t for k, t in v.features.state_dict().items()}
    sd["classifier.0.weight"] = torch.zeros(2, 2)                       # torchvision extras are ignored
    assert {int(k.split(".")[1]) for k in sd if k.startswith("features.")} == set(VGG19_CONV_INDICES[:7])
    torch.save(sd, tmp_path / "vgg.pth")
    v2 = VGG19Features(("conv3_3",), weights_path=tmp_path / "vgg.pth")
    x = torch.rand(1, 3, 32, 32)
    assert torch.equal(v(x)["conv3_3"], v2(x)["conv3_3"])
    assert v(x)["conv3_3"].shape == (1, 256, 8, 8)
    del sd["features.14.weight"]
    torch.save(sd, tmp_path / "bad.pth")
    with pytest.raises(ValueError, match="features.14.weight"):
        VGG19Features(("conv3_3",), weights_path=tmp_path / "bad.pth")


def test_perceptual_and_gram():
    f = torch.randn(2, 4, 5, 6)
    G = gram_matrix(f)
    assert torch.allclose(G[0], f[0].reshape(4, -1) @ f[0].reshape(4, -1).T / (4 * 30))
    for layers in (("conv3_3",), MULTI_LAYERS):
        pl = PerceptualLoss(layers)
        x = torch.rand(1, 3, 32, 32) * 2 - 1
        assert float(pl(x, x)) == 0.0
        y = (x + 0.2 * torch.randn_like(x)).clamp(-1, 1)
        assert float(pl(y, x)) > 0


def test_gradient_penalty_of_a_linear_critic():
    """D(x) = mean(w · x): its input gradient is w / n_pixels-per-sample, so the GP is known."""
    class Lin(nn.Module):
        def __init__(self):
            super().__init__()
            self.w = nn.Parameter(torch.randn(1, 3, 4, 4))

        def forward(self, x, capture=None):
            return (self.w * x).sum(dim=(1, 2, 3), keepdim=True)

    D = Lin()
    gp = gradient_penalty(D, torch.rand(5, 3, 4, 4), torch.rand(5, 3, 4, 4))
    assert torch.allclose(gp, (D.w.norm() - 1) ** 2)
