"""The single-frame teacher depth network theta_single (ResNet18 + monodepth2-style decoder).

The paper calls it "a convolution-based single-frame depth network"; ManyDepth's teacher is a
ResNet18 with the standard monodepth2 decoder, which is what this is. Its depth D_hat feeds the
consistency mask (eq. (7)), the consistency loss (eq. (8)), the rigid flow (eq. (11)) and the
adaptive depth range of the student's cost volume.
"""

from __future__ import annotations

from collections.abc import Sequence

from torch import Tensor, nn

from umdepth.models.depth_decoder import DecoderOutput, DepthDecoder
from umdepth.models.encoders import Encoder

__all__ = ["Teacher"]


class Teacher(nn.Module):
    """Encoder + :class:`DepthDecoder`.

    Args:
        encoder: a single-image encoder.
        decoder: a depth decoder built for ``encoder``'s channels and strides.
    """

    def __init__(self, encoder: Encoder, decoder: DepthDecoder) -> None:
        super().__init__()
        if encoder.num_input_images != 1:
            raise ValueError(f"encoder: the teacher encodes one frame, got num_input_images={encoder.num_input_images}")
        if tuple(decoder.encoder_channels) != tuple(encoder.channels):
            raise ValueError(
                f"decoder: built for encoder channels {decoder.encoder_channels}, the encoder has {encoder.channels}"
            )
        self.encoder = encoder
        self.decoder = decoder

    def forward(self, image: Tensor, scales: Sequence[int] | None = None) -> DecoderOutput:
        """(B, 3, H, W) image in [0, 1] -> sigmoid disparity and depth at ``scales`` (None: all, 0..3)."""
        return self.decoder(self.encoder(image), scales=scales)
