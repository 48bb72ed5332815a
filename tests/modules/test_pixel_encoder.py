"""The bird's-eye-view encoder: uint8 in, the float conversion inside, a wrong raster named."""

import pytest
import torch

from pebc_torchrl.modules import MLPActorCritic, PixelActorCritic, PixelEncoder


def test_the_encoder_reads_uint8_stacks_and_names_anything_else():
    encoder = PixelEncoder(stack=2)
    net = PixelActorCritic(encoder, MLPActorCritic(encoder.out_dim + 6, 5, hidden_dim=16))
    pixels = torch.randint(0, 256, (3, 6, 32, 32), dtype=torch.uint8)
    logits, value = net(pixels, torch.zeros(3, 6))
    # the conversion is /255 inside: the same as feeding the scaled floats to the ConvNet by hand
    torch.testing.assert_close(encoder(pixels), encoder.net(pixels.float() / 255))
    assert logits.shape == value.shape == (3, 5)
    with pytest.raises(ValueError, match="pixels must be uint8 rasters, got torch.float32"):
        encoder(pixels.float())
    with pytest.raises(
        ValueError, match=r"pixels must be \[\*B, 6, 32, 32\] \(a stack of 2 rasters\), got \(3, 3, 32, 32\)"
    ):
        encoder(pixels[:, :3])
