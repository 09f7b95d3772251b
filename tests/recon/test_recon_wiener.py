"""Wiener deconvolution: PSF centring for odd and even sizes, the convolution convention, γ."""

import numpy as np
import pytest
import torch

from recon.baselines import WienerDeconvolution, psf2otf, wiener_deconvolve


def _blur_by_definition(x, psf):
    """Circular blur by the stated convention: y[i,j] = Σ psf[m,n] x[i-(m-h//2), j-(n-w//2)]."""
    h, w = psf.shape
    y = np.zeros_like(x)
    for m in range(h):
        for n in range(w):
            y += psf[m, n] * np.roll(x, (m - h // 2, n - w // 2), axis=(-2, -1))
    return y


@pytest.mark.parametrize("size", [(5, 5), (4, 4), (4, 7), (6, 3)])
@pytest.mark.parametrize("pad_mode", ["wrap", "reflect"])
def test_delta_psf_returns_input_exactly(size, pad_mode):
    x = torch.rand(3, 20, 24, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    psf = torch.zeros(size, dtype=torch.float64)
    psf[size[0] // 2, size[1] // 2] = 1.0
    out = wiener_deconvolve(x, psf, gamma=0.0, pad_mode=pad_mode)
    assert torch.allclose(out, x, atol=1e-12, rtol=0)
    # with gamma > 0 a delta gives exactly x / (1 + gamma): no shift, only the Wiener shrinkage
    out = wiener_deconvolve(x, psf, gamma=0.25, pad_mode=pad_mode)
    assert torch.allclose(out, x / 1.25, atol=1e-12, rtol=0)


@pytest.mark.parametrize("size", [(5, 5), (4, 4), (6, 3)])
@pytest.mark.parametrize("shift", [(1, 0), (0, -1), (-1, 1)])
def test_shifted_delta_returns_shifted_input(size, shift):
    x = torch.rand(2, 16, 18, dtype=torch.float64, generator=torch.Generator().manual_seed(2))
    psf = torch.zeros(size, dtype=torch.float64)
    psf[size[0] // 2 + shift[0], size[1] // 2 + shift[1]] = 1.0
    # the blur by this PSF shifts by +shift; deconvolving by it shifts back by -shift
    blurred = torch.roll(x, shift, dims=(-2, -1))
    assert np.allclose(_blur_by_definition(x.numpy(), psf.numpy()), blurred.numpy())
    assert torch.allclose(wiener_deconvolve(blurred, psf, 0.0, pad_mode="wrap"), x, atol=1e-12)
    assert torch.allclose(wiener_deconvolve(x, psf, 0.0, pad_mode="wrap"), torch.roll(x, (-shift[0], -shift[1]), (-2, -1)), atol=1e-12)
    # reflect padding: the same away from the borders
    out = wiener_deconvolve(blurred, psf, 0.0, pad_mode="reflect")
    assert torch.allclose(out[..., 3:-3, 3:-3], x[..., 3:-3, 3:-3], atol=1e-12)


@pytest.mark.parametrize("size", [(5, 5), (4, 6)])
def test_otf_matches_convolution_definition_and_inverts(size):
    rng = np.random.default_rng(0)
    psf = rng.random(size) * 0.2
    psf[size[0] // 2, size[1] // 2] += 1.0       # well conditioned: |H| >= 1 - 0.2*h*w/... > 0
    psf /= psf.sum()
    x = rng.random((1, 12, 14))
    y_def = _blur_by_definition(x, psf)
    y_otf = torch.fft.ifft2(psf2otf(torch.tensor(psf), (12, 14)) * torch.fft.fft2(torch.tensor(x))).real.numpy()
    assert np.allclose(y_def, y_otf, atol=1e-13)
    rec = wiener_deconvolve(torch.tensor(y_def), torch.tensor(psf), 0.0, pad_mode="wrap")
    assert np.allclose(rec.numpy(), x, atol=1e-9)


def test_learned_gamma_moves_toward_the_best_fixed_gamma():
    g = torch.Generator().manual_seed(0)
    x = torch.rand(4, 3, 32, 32, generator=g)
    psf = torch.ones(3, 5, 5) / 25
    psf[:, 2, 2] += 0.3
    psf = psf / psf.sum((1, 2), keepdim=True)
    y = torch.stack([torch.fft.ifft2(psf2otf(psf, (32, 32)) * torch.fft.fft2(xi)).real for xi in x])
    y = y + 0.02 * torch.randn(y.shape, generator=g)
    grid = np.logspace(-4, 0, 21)
    mse = [float(((wiener_deconvolve(y, psf, gm, pad_mode="wrap") - x) ** 2).mean()) for gm in grid]
    best = grid[int(np.argmin(mse))]
    model = WienerDeconvolution(psf, gamma=1.0, learnable=True, pad_mode="wrap")
    opt = torch.optim.Adam(model.parameters(), lr=0.1)
    for _ in range(150):
        opt.zero_grad()
        loss = ((model(y) - x) ** 2).mean()
        loss.backward()
        opt.step()
    learned = float(model.gamma.detach())
    assert abs(np.log10(learned) - np.log10(best)) < 0.35, (learned, best)
    assert float(loss.detach()) <= min(mse) * 1.01


def test_bad_inputs():
    x = torch.rand(3, 8, 8)
    with pytest.raises(ValueError, match="NaN"):
        wiener_deconvolve(x.clone().fill_(float("nan")), torch.ones(3, 3))
    with pytest.raises(ValueError, match="psf"):
        wiener_deconvolve(x, torch.zeros(3, 3))
    with pytest.raises(ValueError, match="larger than the grid"):
        wiener_deconvolve(x, torch.ones(9, 9), pad_mode="wrap")
    with pytest.raises(ValueError, match="gamma"):
        wiener_deconvolve(x, torch.ones(3, 3), gamma=-1.0)
