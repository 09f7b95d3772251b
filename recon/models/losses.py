"""Losses: perceptual (VGG19 feature + Gram matrix), WGAN-GP critic terms, pix2pix GAN terms.

Perceptual loss (the paper's content loss, weight 10 in the generator objective):
``Σ_layers w_l [ MSE(φ_l(ŷ), φ_l(y)) + g · MSE(Gram(φ_l(ŷ)), Gram(φ_l(y))) ]`` with
``Gram(F) = F Fᵀ / (C H W)`` per sample (``variant="ours"``). Single layer: ``("conv3_3",)``; the
multi-layer option :data:`MULTI_LAYERS` = conv1_2, conv2_2, conv3_3, conv4_3 with equal weights.
Network images in [-1, 1] are mapped to [0, 1] and ImageNet-normalised before VGG.

``variant="paper"`` is the released ``PerceptualLoss`` (``Train/models/losses.py``): features
``features[0..14]`` = conv3_3 *before* its ReLU; the [-1, 1] images fed in unnormalised; one Gram
matrix over the whole batch, ``F`` reshaped to (N·C, H·W), ``F Fᵀ / (N C H W)`` (at batch 8 its
entries are 8x smaller than the per-sample Gram's, and it has cross-sample terms); MSE of
features + MSE of Grams.

WGAN-GP (Gulrajani et al. 2017): critic loss ``E[D(fake)] - E[D(real)] + λ E[(||∇D(x̂)||₂ - 1)²]``
on random interpolates, λ = 10; generator adversarial loss ``-E[D(fake)]``. Patch maps are averaged
to one score per sample before the gradient. Kept as the textbook penalty for both architectures:
ε per sample and the norm over the whole sample (C·H·W). The released code draws one α for the whole
batch and takes the norm over dim 1 (channels) only, penalising per-pixel channel gradients.
"""

from __future__ import annotations

import torch
from torch import nn
import torch.nn.functional as F

from .vgg import VGG19Features

__all__ = ["gram_matrix", "gram_matrix_batch", "PerceptualLoss", "MULTI_LAYERS", "gradient_penalty", "wgan_critic_loss",
           "wgan_generator_loss", "gan_bce_loss"]

MULTI_LAYERS = ("conv1_2", "conv2_2", "conv3_3", "conv4_3")


def gram_matrix(f: torch.Tensor) -> torch.Tensor:
    """(N, C, H, W) -> (N, C, C), normalised by C·H·W."""
    n, c, h, w = f.shape
    v = f.reshape(n, c, h * w)
    return v @ v.transpose(1, 2) / (c * h * w)


def gram_matrix_batch(f: torch.Tensor) -> torch.Tensor:
    """The released code's Gram: (N, C, H, W) -> (N·C, N·C), normalised by N·C·H·W."""
    n, c, h, w = f.shape
    v = f.reshape(n * c, h * w)
    return v @ v.t() / (n * c * h * w)


class PerceptualLoss(nn.Module):
    def __init__(self, layers=("conv3_3",), layer_weights=None, gram_weight: float = 1.0,
                 weights_path=None, variant: str = "ours"):
        super().__init__()
        if variant not in ("ours", "paper"):
            raise ValueError(f"perceptual variant must be 'ours' or 'paper', got {variant!r}")
        self.variant = variant
        if variant == "paper":
            layers = ("conv3_3_pre",)
        self.vgg = VGG19Features(layers, weights_path, normalize=variant == "ours")
        self.layers = tuple(layers)
        lw = layer_weights if layer_weights is not None else [1.0 / len(self.layers)] * len(self.layers)
        if len(lw) != len(self.layers):
            raise ValueError(f"layer_weights has {len(lw)} entries for {len(self.layers)} layers")
        self.layer_weights = [float(x) for x in lw]
        self.gram_weight = float(gram_weight)

    def forward(self, pred_pm1: torch.Tensor, target_pm1: torch.Tensor) -> torch.Tensor:
        to_vgg = (lambda x: x) if self.variant == "paper" else (lambda x: (x + 1) / 2)
        gram = gram_matrix_batch if self.variant == "paper" else gram_matrix
        fp = self.vgg(to_vgg(pred_pm1))
        with torch.no_grad():
            ft = self.vgg(to_vgg(target_pm1))
        loss = pred_pm1.new_zeros(())
        for name, w in zip(self.layers, self.layer_weights):
            loss = loss + w * F.mse_loss(fp[name], ft[name])
            if self.gram_weight:
                loss = loss + w * self.gram_weight * F.mse_loss(gram(fp[name]), gram(ft[name]))
        return loss


def _score(critic, image, capture):
    return critic(image, capture).flatten(1).mean(1)


def gradient_penalty(critic, real: torch.Tensor, fake: torch.Tensor, capture: torch.Tensor | None = None,
                     generator: torch.Generator | None = None) -> torch.Tensor:
    """Mean of (||∇_x̂ D(x̂)||₂ - 1)² over samples, x̂ = ε real + (1-ε) fake, ε ~ U(0,1) per sample."""
    eps = torch.rand((real.shape[0], 1, 1, 1), generator=generator, dtype=real.dtype).to(real.device)
    xh = (eps * real + (1 - eps) * fake).requires_grad_(True)
    s = _score(critic, xh, capture)
    (g,) = torch.autograd.grad(s.sum(), xh, create_graph=True)
    return ((g.flatten(1).norm(dim=1) - 1) ** 2).mean()


def wgan_critic_loss(critic, real, fake, capture=None, gp_weight: float = 10.0, generator=None, gp_critic=None):
    """Returns (loss, wasserstein_estimate, gp). ``gp_critic``: the bare module to take the penalty's
    double backward through when ``critic`` is a DDP wrapper (DDP does not support it; the
    parameters' gradients are still all-reduced by the one backward of the loss)."""
    d_real = _score(critic, real, capture).mean()
    d_fake = _score(critic, fake, capture).mean()
    gp = gradient_penalty(gp_critic if gp_critic is not None else critic, real, fake, capture, generator)
    return d_fake - d_real + gp_weight * gp, (d_real - d_fake).detach(), gp.detach()


def wgan_generator_loss(critic, fake, capture=None) -> torch.Tensor:
    return -_score(critic, fake, capture).mean()


def gan_bce_loss(logits: torch.Tensor, real: bool) -> torch.Tensor:
    """pix2pix's vanilla GAN loss on a patch-logit map."""
    return F.binary_cross_entropy_with_logits(logits, torch.full_like(logits, 1.0 if real else 0.0))
