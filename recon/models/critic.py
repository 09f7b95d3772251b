"""PatchGAN critic / discriminator (pix2pix's ``NLayerDiscriminator``, n_layers = 3, 64 channels).

Layers: 4x4 conv stride 2 (in -> 64) + LeakyReLU 0.2; two 4x4 stride-2 convs (128, 256) and one
stride-1 conv (512), each with norm + LeakyReLU 0.2; a 4x4 stride-1 conv to one channel: a map of
patch scores (70x70 receptive field). ``conditional=True`` scores ``cat(capture, image)`` (pix2pix).
For WGAN-GP the norm must not mix samples (the gradient penalty is per sample): instance norm
(default) or none, never batch norm.
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["PatchCritic"]


class PatchCritic(nn.Module):
    def __init__(self, in_channels: int = 3, base_channels: int = 64, n_layers: int = 3, norm: str = "instance",
                 conditional: bool = False):
        super().__init__()
        if norm not in ("instance", "none"):
            raise ValueError(f"critic norm must be 'instance' or 'none' (batch norm breaks the per-sample "
                             f"gradient penalty), got {norm!r}")
        self.config = dict(in_channels=in_channels, base_channels=base_channels, n_layers=n_layers, norm=norm,
                           conditional=conditional)
        cin = 2 * in_channels if conditional else in_channels
        layers = [nn.Conv2d(cin, base_channels, 4, 2, 1), nn.LeakyReLU(0.2, True)]
        c = base_channels
        for n in range(1, n_layers + 1):
            cout = base_channels * min(2**n, 8)
            stride = 2 if n < n_layers else 1
            layers += [nn.Conv2d(c, cout, 4, stride, 1, bias=norm == "none"),
                       nn.InstanceNorm2d(cout) if norm == "instance" else nn.Identity(),
                       nn.LeakyReLU(0.2, True)]
            c = cout
        layers.append(nn.Conv2d(c, 1, 4, 1, 1))
        self.net = nn.Sequential(*layers)

    def forward(self, image: torch.Tensor, capture: torch.Tensor | None = None) -> torch.Tensor:
        if self.config["conditional"]:
            if capture is None:
                raise ValueError("conditional critic needs the capture")
            image = torch.cat([capture, image], dim=1)
        return self.net(image)
