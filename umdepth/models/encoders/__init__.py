"""Depth/pose encoders behind one interface (:class:`Encoder`) and one config (:class:`EncoderConfig`).

``build_encoder(cfg)`` constructs the encoder ``cfg.name`` and, when ``cfg.weights`` is set, loads that
checkpoint by parameter name (classifier keys are reported, not loaded).
"""

from __future__ import annotations

from umdepth.models.encoders.base import Encoder, EncoderConfig

__all__ = ["Encoder", "EncoderConfig", "build_encoder"]


def build_encoder(cfg: EncoderConfig) -> Encoder:
    """Build (and optionally load) the encoder described by ``cfg``.

    Raises:
        ConfigError: inconsistent fields (e.g. ``dims`` with a ResNet, ``weights`` at width != 1).
        FileNotFoundError / WeightsError: ``cfg.weights`` is missing or does not match.
    """
    cfg.validate()
    norm = cfg.resolved_input_norm()
    encoder: Encoder
    if cfg.is_resnet:
        from umdepth.models.encoders.resnet import ResNetEncoder

        depth = int(cfg.name[len("resnet") :])
        encoder = ResNetEncoder(depth, width=cfg.width, num_input_images=cfg.num_input_images, input_norm=norm)
    else:
        from umdepth.models.encoders.groupmamba import GroupMambaEncoder

        shape = cfg.groupmamba_shape()
        encoder = GroupMambaEncoder(
            stem_channels=shape["stem_channels"],  # type: ignore[arg-type]
            dims=shape["dims"],  # type: ignore[arg-type]
            depths=shape["depths"],  # type: ignore[arg-type]
            mlp_ratios=shape["mlp_ratios"],  # type: ignore[arg-type]
            d_state=cfg.d_state,
            drop_path=cfg.drop_path,
            num_input_images=cfg.num_input_images,
            input_norm=norm,
            scan_impl=cfg.scan_impl,
        )
    if cfg.weights is not None:
        from umdepth.models.weights import load_weights

        load_weights(encoder, cfg.weights)
    return encoder
