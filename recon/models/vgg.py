"""VGG19 feature extractor (Simonyan & Zisserman 2015, configuration "E"), written here because
torchvision is not usable in this environment.

Layout and state-dict keys are those of ``torchvision.models.vgg19().features``: ``features.N.weight``
/ ``features.N.bias`` for the 16 convolutions at indices
``0, 2, 5, 7, 10, 12, 14, 16, 19, 21, 23, 25, 28, 30, 32, 34`` (a full torchvision state dict, with its
``classifier.*`` keys, loads too; they are ignored). Layer names: ``conv3_3`` is ``features.14``;
its ReLU output (``features.15``) is what :meth:`VGG19Features.forward` returns for ``"conv3_3"``;
``"conv3_3_pre"`` (any ``<conv>_pre``) is the convolution's output before its ReLU (``features.14``:
what the released code's ``features[0..14]``, misnamed ``conv_3_2_layer``, returns).

Weights: from a local file (``torch.save`` of such a state dict; e.g. ``vgg19-dcbb9e9d.pth``); no
download is attempted. Without a file the network is randomly initialised (Kaiming) and a
:class:`VGGWeightsWarning` says so: random VGG features still define a valid (weaker) perceptual
loss, as used in the tests.

Input: RGB in [0, 1], normalised inside with the ImageNet mean/std that the weights expect
(``normalize=True``, ours); ``normalize=False`` passes the input unchanged (the released code feeds
the network's [-1, 1] images straight in: its ``normalize()`` is never called).
"""

from __future__ import annotations

import warnings
from pathlib import Path

import torch
from torch import nn

__all__ = ["VGG19Features", "VGGWeightsWarning", "VGG19_LAYERS", "VGG19_CONV_INDICES"]

_CFG = [64, 64, "M", 128, 128, "M", 256, 256, 256, 256, "M", 512, 512, 512, 512, "M", 512, 512, 512, 512, "M"]


def _layer_names() -> dict[str, int]:
    names, block, conv, idx = {}, 1, 1, 0
    for v in _CFG:
        if v == "M":
            names[f"pool{block}"] = idx
            idx += 1
            block, conv = block + 1, 1
        else:
            names[f"conv{block}_{conv}"] = idx + 1  # output of the ReLU after the conv
            idx += 2
            conv += 1
    return names


_RELU_LAYERS = _layer_names()
#: indices of the convolutions in ``features``.
VGG19_CONV_INDICES = tuple(i - 1 for n, i in _RELU_LAYERS.items() if n.startswith("conv"))
#: layer name -> index in ``features`` whose output is returned (ReLU after the named conv; ``*_pre``: the conv).
VGG19_LAYERS = {**_RELU_LAYERS, **{f"{n}_pre": i - 1 for n, i in _RELU_LAYERS.items() if n.startswith("conv")}}


class VGGWeightsWarning(UserWarning):
    """VGG19 runs with random weights (no weights file given)."""


class VGG19Features(nn.Module):
    """Frozen VGG19 ``features`` returning the activations of named layers.

    Parameters
    ----------
    layers : names from :data:`VGG19_LAYERS` (e.g. ``("conv3_3",)``).
    weights_path : local state-dict file, or None for random init (with a warning).
    """

    MEAN = (0.485, 0.456, 0.406)
    STD = (0.229, 0.224, 0.225)

    def __init__(self, layers=("conv3_3",), weights_path: str | Path | None = None, seed: int = 0,
                 normalize: bool = True):
        super().__init__()
        self.normalize = bool(normalize)
        unknown = [n for n in layers if n not in VGG19_LAYERS]
        if unknown or not layers:
            raise ValueError(f"unknown VGG19 layers {unknown}; valid: {sorted(VGG19_LAYERS)}")
        self.layers = tuple(layers)
        self.last = max(VGG19_LAYERS[n] for n in self.layers)
        feats, cin = [], 3
        for v in _CFG:
            if v == "M":
                feats.append(nn.MaxPool2d(2, 2))
            else:
                feats += [nn.Conv2d(cin, v, 3, padding=1), nn.ReLU(inplace=False)]
                cin = v
        self.features = nn.Sequential(*feats[: self.last + 1])
        self.register_buffer("mean", torch.tensor(self.MEAN).view(1, 3, 1, 1))
        self.register_buffer("std", torch.tensor(self.STD).view(1, 3, 1, 1))
        if weights_path is not None:
            self.load_weights(weights_path)
        else:
            g = torch.Generator().manual_seed(seed)
            for m in self.features:
                if isinstance(m, nn.Conv2d):
                    with torch.no_grad():
                        m.weight.copy_(torch.randn(m.weight.shape, generator=g) * (2.0 / (m.in_channels * 9)) ** 0.5)
                        m.bias.zero_()
            warnings.warn("VGG19 has random weights (no weights_path given): the perceptual loss uses random "
                          "features. Pass a local torchvision-format state dict (features.N.weight) for the "
                          "paper's ImageNet features.", VGGWeightsWarning, stacklevel=2)
        for p in self.parameters():
            p.requires_grad_(False)
        self.eval()

    def load_weights(self, path: str | Path) -> None:
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"VGG19 weights file {str(path)!r} does not exist")
        sd = torch.load(path, map_location="cpu", weights_only=True)
        if isinstance(sd, dict) and "state_dict" in sd:
            sd = sd["state_dict"]
        want = {f"{i}.{p}" for i in VGG19_CONV_INDICES if i <= self.last for p in ("weight", "bias")}
        got = {k[len("features."):]: v for k, v in sd.items() if k.startswith("features.")}
        missing = sorted(want - set(got), key=lambda s: int(s.split(".")[0]))
        if missing:
            raise ValueError(f"VGG19 weights {str(path)!r} lack {['features.' + m for m in missing[:6]]}"
                             f"{' ...' if len(missing) > 6 else ''}; expected torchvision's vgg19 state dict "
                             f"keys 'features.N.weight'/'features.N.bias' for N in {VGG19_CONV_INDICES}")
        own = self.features.state_dict()
        for k in want:
            if tuple(got[k].shape) != tuple(own[k].shape):
                raise ValueError(f"VGG19 weights {str(path)!r}: features.{k} has shape {tuple(got[k].shape)}, "
                                 f"expected {tuple(own[k].shape)}")
        self.features.load_state_dict({k: got[k] for k in want}, strict=True)

    def train(self, mode: bool = True):  # always frozen
        return super().train(False)

    def forward(self, x01: torch.Tensor) -> dict[str, torch.Tensor]:
        h = (x01 - self.mean) / self.std if self.normalize else x01
        out, wanted = {}, {VGG19_LAYERS[n]: n for n in self.layers}
        for i, layer in enumerate(self.features):
            h = layer(h)
            if i in wanted:
                out[wanted[i]] = h
        return out
