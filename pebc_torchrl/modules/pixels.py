"""A bird's-eye-view encoder under the vector actor-critics: the networks that train from the toy world's raster.

Examples:
    >>> import torch
    >>> from pebc_torchrl.modules import MLPActorCritic, PixelActorCritic, PixelEncoder
    >>> encoder = PixelEncoder(stack=2)
    >>> net = PixelActorCritic(encoder, MLPActorCritic(encoder.out_dim + 6, 7))
    >>> pixels = torch.randint(0, 256, (4, 6, 32, 32), dtype=torch.uint8)
    >>> logits, action_value = net(pixels, torch.zeros(4, 6))
    >>> logits.shape, action_value.shape
    (torch.Size([4, 7]), torch.Size([4, 7]))
"""

from __future__ import annotations

import torch
from torch import nn
from torchrl.modules import ConvNet

from pebc_torchrl.envs.observation import RASTER_SIZE

__all__ = ["PixelActorCritic", "PixelEncoder"]


class PixelEncoder(nn.Module):
    """uint8 rasters [*B, 3 * stack, 32, 32] -> features [*B, out_dim]: TorchRL's ``ConvNet`` (three 2-strided
    convolutions, ELU) on the rasters scaled to [0, 1] (the float conversion happens here, on the batch's
    device: a dataset keeps its frames uint8)."""

    def __init__(
        self, stack: int = 2, channels: tuple[int, ...] = (32, 64, 64), kernel_sizes: tuple[int, ...] = (5, 3, 3)
    ) -> None:
        super().__init__()
        self.stack = stack
        self.net = ConvNet(in_features=3 * stack, num_cells=list(channels), kernel_sizes=list(kernel_sizes), strides=2)
        with torch.no_grad():
            self.out_dim = int(self.net(torch.zeros(1, 3 * stack, RASTER_SIZE, RASTER_SIZE)).shape[-1])

    def forward(self, pixels: torch.Tensor) -> torch.Tensor:
        if pixels.dtype != torch.uint8:
            raise ValueError(f"pixels must be uint8 rasters, got {pixels.dtype}")
        if tuple(pixels.shape[-3:]) != (3 * self.stack, RASTER_SIZE, RASTER_SIZE):
            raise ValueError(
                f"pixels must be [*B, {3 * self.stack}, {RASTER_SIZE}, {RASTER_SIZE}] (a stack of "
                f"{self.stack} rasters), got {tuple(pixels.shape)}"
            )
        batch = pixels.shape[:-3]
        features = self.net(pixels.reshape(-1, *pixels.shape[-3:]).float() / 255.0)
        return features.reshape(*batch, -1)


class PixelActorCritic(nn.Module):
    """``(logits, action_value) = head(cat(encoder(pixels), observation))``: any vector actor-critic
    (``MLPActorCritic``, ``ActionQueryActorCritic``) built for ``encoder.out_dim + P`` inputs, reading the
    encoder's features beside the ``observation`` [*B, P] (the ego's speed, acceleration, yaw rate and command).
    Wrap it as ``TensorDictModule(net, in_keys=["pixels", "observation"], out_keys=["logits", "action_value"])``:
    the losses read only those two outputs (encoder-agnostic)."""

    def __init__(self, encoder: PixelEncoder, head: nn.Module) -> None:
        super().__init__()
        self.encoder, self.head = encoder, head

    def forward(self, pixels: torch.Tensor, observation: torch.Tensor):
        return self.head(torch.cat([self.encoder(pixels), observation.to(torch.float32)], -1))
