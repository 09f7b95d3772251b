"""recon: torch reconstruction for thin-plate-lens captures (Peng et al. 2019).

Subpackages and modules
-----------------------
- :mod:`recon.data`       dataset layout reader (``CaptureDataset``), crops, flips, noise augmentation.
- :mod:`recon.psfmap`     PSF maps (PSFs sampled along the field radius) and their files.
- :mod:`recon.synthetic`  a small synthetic capture set (scikit-image images, thin-plate-like PSF).
- :mod:`recon.baselines`  Wiener, cross-channel TV (ADMM), radial ring / tile processing.
- :mod:`recon.models`     U-Net generator, PatchGAN critic, VGG19, perceptual and adversarial losses.
- :mod:`recon.train`      ``python -m recon.train CONFIG.toml``.
- :mod:`recon.eval`       ``python -m recon.eval --data OUT --method M``; tables, worst patches, viewer.

All images inside ``recon`` are **linear** camera RGB in [0, 1] (the dataset's ``capture_rgb.exr`` /
``gt_rgb.exr``); networks see ``2 x - 1`` in [-1, 1]. sRGB encoding is applied only for metrics
"on sRGB-encoded images" and for previews.
"""

__all__ = ["data", "psfmap", "synthetic", "baselines", "models", "metrics", "color"]
