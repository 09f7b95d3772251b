"""The paper's U-Net generator (Peng et al. 2019, released code; facts in shared/DESIGN.md).

- encoder: ``depth`` (6) stride-2 4x4 convolutions, channels ``min(base * 2^i, max)``
  (64-128-256-512-512-512), instance norm (none on the first layer, as in pix2pix, and none on the
  innermost one, whose map may be 1x1), PReLU;
- decoder: nearest-neighbour x2 upsampling + 3x3 convolution (no transposed-conv checkerboard),
  instance norm, PReLU, skip connections by concatenation, dropout 0.5 in the ``n_dropout`` (2)
  blocks nearest the bottleneck; last block: upsample + 3x3 conv to 3 channels + tanh;
- residual output: ``clamp(x + G(x), -1, 1)`` on images in [-1, 1].

``zero_init_output`` (default True; not stated in the paper) zeroes the last convolution so the
network starts as the identity and training starts at the capture's own PSNR.
Inputs must be multiples of ``2**depth`` in H and W: :meth:`UNetGenerator.forward_padded` pads
(reflect) and crops for other sizes.
"""

from __future__ import annotations

import torch
from torch import nn
import torch.nn.functional as F

__all__ = ["UNetGenerator", "PaperUNetGenerator", "build_generator"]


def _norm(kind: str, ch: int) -> nn.Module:
    if kind == "instance":
        return nn.InstanceNorm2d(ch)
    if kind == "batch":
        return nn.BatchNorm2d(ch)
    if kind == "none":
        return nn.Identity()
    raise ValueError(f"norm must be 'instance', 'batch' or 'none', got {kind!r}")


class UNetGenerator(nn.Module):
    """U-Net generator; see the module notes. Parameters are stored in :attr:`config` (checkpoints)."""

    def __init__(self, in_channels: int = 3, out_channels: int = 3, base_channels: int = 64, depth: int = 6,
                 max_channels: int = 512, norm: str = "instance", dropout: float = 0.5, n_dropout: int = 2,
                 residual: bool = True, zero_init_output: bool = True):
        super().__init__()
        if depth < 1 or base_channels < 1:
            raise ValueError(f"depth and base_channels must be >= 1, got {depth}, {base_channels}")
        if residual and in_channels != out_channels:
            raise ValueError("residual output needs in_channels == out_channels")
        if not 0 <= dropout < 1:
            raise ValueError(f"dropout must lie in [0, 1), got {dropout}")
        self.config = dict(in_channels=in_channels, out_channels=out_channels, base_channels=base_channels,
                           depth=depth, max_channels=max_channels, norm=norm, dropout=dropout,
                           n_dropout=n_dropout, residual=residual, zero_init_output=zero_init_output)
        ch = [min(base_channels * 2**i, max_channels) for i in range(depth)]
        self.channels = ch
        self.downs = nn.ModuleList()
        prev = in_channels
        for i, c in enumerate(ch):
            use_norm = 0 < i < depth - 1
            self.downs.append(nn.Sequential(
                nn.Conv2d(prev, c, 4, stride=2, padding=1, bias=not use_norm),
                _norm(norm, c) if use_norm else nn.Identity(),
                nn.PReLU(c)))
            prev = c
        self.ups = nn.ModuleList()
        for j, level in enumerate(range(depth - 1, 0, -1)):
            cin = ch[level] if j == 0 else 2 * ch[level]
            cout = ch[level - 1]
            self.ups.append(nn.Sequential(
                nn.Upsample(scale_factor=2, mode="nearest"),
                nn.Conv2d(cin, cout, 3, padding=1, bias=norm == "none"),
                _norm(norm, cout),
                nn.PReLU(cout),
                nn.Dropout(dropout) if (j < n_dropout and dropout > 0) else nn.Identity()))
        self.final = nn.Sequential(nn.Upsample(scale_factor=2, mode="nearest"),
                                   nn.Conv2d(2 * ch[0] if depth > 1 else ch[0], out_channels, 3, padding=1))
        if zero_init_output:
            nn.init.zeros_(self.final[1].weight)
            nn.init.zeros_(self.final[1].bias)

    @property
    def multiple(self) -> int:
        return 2 ** self.config["depth"]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        m = self.multiple
        if x.ndim != 4 or x.shape[1] != self.config["in_channels"]:
            raise ValueError(f"UNetGenerator expects (N, {self.config['in_channels']}, H, W), got {tuple(x.shape)}")
        if x.shape[-2] % m or x.shape[-1] % m:
            raise ValueError(f"UNetGenerator (depth {self.config['depth']}) needs H and W multiples of {m}, "
                             f"got {tuple(x.shape[-2:])}; use forward_padded() or crop to a multiple")
        skips = []
        h = x
        for down in self.downs:
            h = down(h)
            skips.append(h)
        for j, up in enumerate(self.ups):
            h = up(h if j == 0 else torch.cat([h, skips[-1 - j]], dim=1))
        h = self.final(torch.cat([h, skips[0]], dim=1) if len(self.downs) > 1 else h)
        g = torch.tanh(h)
        return torch.clamp(x + g, -1.0, 1.0) if self.config["residual"] else g

    def forward_padded(self, x: torch.Tensor) -> torch.Tensor:
        """Forward on any size: reflect-pad H, W up to a multiple of ``2**depth``, crop back."""
        m = self.multiple
        H, W = x.shape[-2:]
        ph, pw = (-H) % m, (-W) % m
        if ph or pw:
            mode = "reflect" if (ph < H and pw < W) else "replicate"
            xp = F.pad(x, (pw // 2, pw - pw // 2, ph // 2, ph - ph // 2), mode=mode)
            return self.forward(xp)[..., ph // 2:ph // 2 + H, pw // 2:pw // 2 + W]
        return self.forward(x)


class PaperUNetGenerator(nn.Module):
    """The released generator exactly (qilinsun/LearnedLargeFOV ``Train/models/networks.py``,
    ``UnetGenerator`` with ``ngf=64``, instance norm without affine, dropout on, residual on).

    Structure, outermost first (6 stride-2 convolutions; inputs multiples of 64):

    - outermost block: 3x3 conv 3->64 (full resolution) + PReLU + 4x4/2 conv 64->64, the inner
      blocks, then PReLU + x2 nearest upsample + 3x3 conv 128->64 + PReLU + 3x3 conv 64->3 + tanh;
    - four blocks (64->128, 128->256, 256->512, 512->512): ``PReLU -> 4x4/2 conv -> IN``, the inner
      blocks, ``PReLU -> x2 upsample -> 3x3 conv (2·inner -> outer) -> IN``, output concatenated with
      the block's input; dropout 0.5 after the up path of the 512->512 block next to the innermost
      one only;
    - innermost block (512->512): ``PReLU -> 4x4/2 conv -> IN -> PReLU -> x2 upsample -> 3x3 conv ->
      IN`` (instance norm on the innermost down conv too);
    - one PReLU (a single slope) shared by all its uses inside a block; convolution biases on (the
      released code sets ``use_bias`` for instance norm); PyTorch's default initialisation (the
      released ``netG.apply(weights_init)`` is commented out);
    - output ``clamp(x + G(x), -1, 1)`` (``learn_residual``).

    Sizes: multiples of 64, at least 128 (the innermost instance norm needs more than a 1x1 map;
    the paper trains on 512² crops, innermost 8x8). 21,461,897 parameters.

    Inference: the released test script never calls ``eval()``, so its dropout stays on at test
    time. :func:`recon.train.predict` calls ``eval()`` (deterministic estimates that a metric can
    be reported for); ``inference_dropout=True`` keeps dropout on as released.
    """

    def __init__(self, in_channels: int = 3, ngf: int = 64, dropout: float = 0.5, inference_dropout: bool = False):
        super().__init__()
        if in_channels != 3:
            raise ValueError("the released generator is RGB -> RGB (in_channels 3)")
        self.config = dict(arch="paper", in_channels=in_channels, ngf=ngf, dropout=dropout,
                           inference_dropout=inference_dropout, depth=6, residual=True)
        self.inference_dropout = inference_dropout
        # (outer, inner) channels from the innermost block outwards, as the released code builds them
        self.block_channels = [(ngf * 8, ngf * 8), (ngf * 8, ngf * 8), (ngf * 4, ngf * 8), (ngf * 2, ngf * 4),
                               (ngf, ngf * 2)]
        inner = None
        for i, (outer, inn) in enumerate(self.block_channels):
            inner = _PaperBlock(outer, inn, inner, innermost=i == 0, dropout=dropout if i == 1 else 0.0)
        self.inner = inner
        self.prelu = nn.PReLU()
        self.conv1 = nn.Conv2d(in_channels, ngf, 3, 1, 1)
        self.conv2 = nn.Conv2d(ngf, ngf, 4, 2, 1)
        self.up = nn.Upsample(scale_factor=2, mode="nearest")
        self.conv_up = nn.Conv2d(2 * ngf, ngf, 3, 1, 1)
        self.conv_up2 = nn.Conv2d(ngf, in_channels, 3, 1, 1)

    multiple = 64

    def train(self, mode: bool = True):
        super().train(mode)
        if self.inference_dropout:
            for m in self.modules():
                if isinstance(m, nn.Dropout):
                    m.train(True)
        return self

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.ndim != 4 or x.shape[1] != 3 or x.shape[-2] % 64 or x.shape[-1] % 64 or min(x.shape[-2:]) < 128:
            raise ValueError(f"PaperUNetGenerator expects (N, 3, H, W) with H, W multiples of 64 and >= 128 (the "
                             f"innermost instance norm needs a 2x2 map), got {tuple(x.shape)}; use forward_padded()")
        p = self.prelu
        h = self.conv2(p(self.conv1(x)))
        h = self.inner(h)
        h = torch.tanh(self.conv_up2(p(self.conv_up(self.up(p(h))))))
        return torch.clamp(x + h, -1.0, 1.0)

    forward_padded = UNetGenerator.forward_padded


class _PaperBlock(nn.Module):
    """One ``UnetSkipConnectionBlock`` (not outermost) of the released code; see PaperUNetGenerator."""

    def __init__(self, outer: int, inner: int, sub: nn.Module | None, innermost: bool, dropout: float):
        super().__init__()
        self.prelu = nn.PReLU()
        self.down = nn.Conv2d(outer, inner, 4, 2, 1, bias=True)
        self.norm = nn.InstanceNorm2d(inner)            # affine=False: no parameters
        self.norm_up = nn.InstanceNorm2d(outer)         # the released code reuses its in_norm here (same op)
        self.sub = sub
        self.up = nn.Upsample(scale_factor=2, mode="nearest")
        self.conv = nn.Conv2d(inner if innermost else 2 * inner, outer, 3, 1, 1)
        self.drop = nn.Dropout(dropout) if dropout > 0 else nn.Identity()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        p = self.prelu
        h = self.norm(self.down(p(x)))
        if self.sub is not None:
            h = self.sub(h)
        h = self.drop(self.norm_up(self.conv(self.up(p(h)))))
        return torch.cat([h, x], dim=1)


def build_generator(arch: str = "ours", **kw) -> nn.Module:
    """``arch="paper"``: :class:`PaperUNetGenerator` (keywords ``dropout``, ``inference_dropout``);
    ``"ours"``: :class:`UNetGenerator` (all its keywords)."""
    if arch == "paper":
        return PaperUNetGenerator(dropout=kw.get("dropout", 0.5), inference_dropout=kw.get("inference_dropout", False))
    if arch == "ours":
        kw = {k: v for k, v in kw.items() if k not in ("inference_dropout",)}
        return UNetGenerator(**kw)
    raise ValueError(f"generator arch must be 'paper' or 'ours', got {arch!r}")
