"""Networks and losses: the paper's U-Net generator, PatchGAN critic, VGG19, perceptual/GAN losses."""

from .critic import PatchCritic, build_critic
from .losses import (MULTI_LAYERS, PerceptualLoss, gan_bce_loss, gradient_penalty, gram_matrix, gram_matrix_batch,
                     wgan_critic_loss, wgan_generator_loss)
from .unet import PaperUNetGenerator, UNetGenerator, build_generator
from .vgg import VGG19_CONV_INDICES, VGG19_LAYERS, VGG19Features, VGGWeightsWarning

__all__ = ["UNetGenerator", "PaperUNetGenerator", "build_generator", "PatchCritic", "build_critic", "VGG19Features", "VGGWeightsWarning", "VGG19_LAYERS",
           "VGG19_CONV_INDICES", "PerceptualLoss", "MULTI_LAYERS", "gram_matrix", "gram_matrix_batch", "gradient_penalty",
           "wgan_critic_loss", "wgan_generator_loss", "gan_bce_loss"]
