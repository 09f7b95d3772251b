"""PatchGAN critic / discriminator (pix2pix's ``NLayerDiscriminator``, n_layers = 3, 64 channels).

Layers: 4x4 conv stride 2 (in -> 64) + LeakyReLU 0.2; two 4x4 stride-2 convs (128, 256) and one
stride-1 conv (512), each with norm + LeakyReLU 0.2; a 4x4 stride-1 conv to one channel: a map of
patch scores (70x70 receptive field). ``conditional=True`` scores ``cat(capture, image)`` (pix2pix).
For WGAN-GP the norm must not mix samples (the gradient penalty is per sample): instance norm
(default) or none, never batch norm.

``arch="paper"`` (:func:`build_critic`) is the released ``NLayerDiscriminator`` exactly
(qilinsun/LearnedLargeFOV ``Train/models/networks.py``; ``define_D(opt.output_nc, ...)``:
unconditional, 3 input channels): padding ``ceil((4-1)/2) = 2`` (patch map 67² at 512² input; ours,
padding 1, gives 62²), convolution biases on also before instance norm (affine-free), weights
N(0, 0.02) and biases 0 (``weights_init``). Ours keeps padding 1, no bias before a norm and
PyTorch's default initialisation.
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["PatchCritic", "build_critic"]


class PatchCritic(nn.Module):
    def __init__(self, in_channels: int = 3, base_channels: int = 64, n_layers: int = 3, norm: str = "instance",
                 conditional: bool = False, padding: int = 1, bias_before_norm: bool = False, init: str = "default"):
        super().__init__()
        if norm not in ("instance", "none"):
            raise ValueError(f"critic norm must be 'instance' or 'none' (batch norm breaks the per-sample "
                             f"gradient penalty), got {norm!r}")
        if init not in ("default", "normal_0.02"):
            raise ValueError(f"critic init must be 'default' or 'normal_0.02', got {init!r}")
        self.config = dict(in_channels=in_channels, base_channels=base_channels, n_layers=n_layers, norm=norm,
                           conditional=conditional, padding=padding, bias_before_norm=bias_before_norm, init=init)
        cin = 2 * in_channels if conditional else in_channels
        pad = padding
        layers = [nn.Conv2d(cin, base_channels, 4, 2, pad), nn.LeakyReLU(0.2, True)]
        c = base_channels
        for n in range(1, n_layers + 1):
            cout = base_channels * min(2**n, 8)
            stride = 2 if n < n_layers else 1
            layers += [nn.Conv2d(c, cout, 4, stride, pad, bias=norm == "none" or bias_before_norm),
                       nn.InstanceNorm2d(cout) if norm == "instance" else nn.Identity(),
                       nn.LeakyReLU(0.2, True)]
            c = cout
        layers.append(nn.Conv2d(c, 1, 4, 1, pad))
        self.net = nn.Sequential(*layers)
        if init == "normal_0.02":
            for m in self.net:
                if isinstance(m, nn.Conv2d):
                    nn.init.normal_(m.weight, 0.0, 0.02)
                    nn.init.zeros_(m.bias)

    def forward(self, image: torch.Tensor, capture: torch.Tensor | None = None) -> torch.Tensor:
        if self.config["conditional"]:
            if capture is None:
                raise ValueError("conditional critic needs the capture")
            image = torch.cat([capture, image], dim=1)
        return self.net(image)


def build_critic(arch: str = "ours", **kw) -> PatchCritic:
    """``"paper"``: the released critic (see the module notes; ``base_channels``/``n_layers`` may still
    be given); ``"ours"``: :class:`PatchCritic` with the given keywords."""
    if arch == "paper":
        return PatchCritic(in_channels=3, base_channels=kw.get("base_channels", 64), n_layers=kw.get("n_layers", 3),
                           norm="instance", conditional=False, padding=2, bias_before_norm=True, init="normal_0.02")
    if arch == "ours":
        return PatchCritic(**kw)
    raise ValueError(f"critic arch must be 'paper' or 'ours', got {arch!r}")
