r"""Edge-aware smoothness of mean-normalised disparity (eq. (6)).

.. math::

    L_{sm} = |\partial_x d^*_t| e^{-|\partial_x I_t|} + |\partial_y d^*_t| e^{-|\partial_y I_t|},
    \qquad d^*_t = d_t / \bar d_t

``d_t`` is the disparity (inverse depth) at one scale and ``I_t`` the target image at the same scale. As in
monodepth2 the image gradient is the mean absolute difference over colour channels, each of the two terms
is averaged over its own (``H x (W-1)`` resp. ``(H-1) x W``) map, and ``bar d_t`` is the per-image mean
(``+1e-7``). The per-scale weight ``lambda_sm / 2^s`` is applied by the objective (eq. (17)).
"""

from __future__ import annotations

from torch import Tensor

__all__ = ["normalise_disparity", "smoothness_loss"]


def normalise_disparity(disp: Tensor, eps: float = 1e-7) -> Tensor:
    """``d / mean(d)`` per image (eq. (6)'s ``d^*``), removing the scale ambiguity.

    Args:
        disp: ``(B, 1, H, W)`` disparity.
        eps: added to the mean.

    Returns:
        ``(B, 1, H, W)``.
    """
    return disp / (disp.mean(dim=(2, 3), keepdim=True) + eps)


def smoothness_loss(disp: Tensor, image: Tensor, *, normalise: bool = True) -> Tensor:
    """Edge-aware first-order smoothness of eq. (6), reduced to a scalar.

    Args:
        disp: ``(B, 1, H, W)`` disparity ``d_t`` (``1 / depth``, or the network's sigmoid output).
        image: ``(B, C, H, W)`` target image at the same resolution.
        normalise: divide the disparity by its per-image mean first (eq. (6); monodepth2 does).

    Returns:
        Scalar loss; 0 for a constant disparity.
    """
    if disp.ndim != 4 or disp.shape[1] != 1:
        raise ValueError(f"smoothness_loss: disp: expected shape (B, 1, H, W), got {tuple(disp.shape)}")
    if image.ndim != 4 or image.shape[0] != disp.shape[0] or image.shape[-2:] != disp.shape[-2:]:
        raise ValueError(
            f"smoothness_loss: image: expected shape (B, C, {disp.shape[2]}, {disp.shape[3]}) "
            f"with B = {disp.shape[0]}, "
            f"got {tuple(image.shape)}"
        )
    d = normalise_disparity(disp) if normalise else disp
    grad_d_x = (d[:, :, :, :-1] - d[:, :, :, 1:]).abs()
    grad_d_y = (d[:, :, :-1, :] - d[:, :, 1:, :]).abs()
    # the image only weights the penalty: no gradient flows into it
    img = image.detach()
    grad_i_x = (img[:, :, :, :-1] - img[:, :, :, 1:]).abs().mean(1, keepdim=True)
    grad_i_y = (img[:, :, :-1, :] - img[:, :, 1:, :]).abs().mean(1, keepdim=True)
    return (grad_d_x * (-grad_i_x).exp()).mean() + (grad_d_y * (-grad_i_y).exp()).mean()
