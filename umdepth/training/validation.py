"""Training-time depth validation: the evaluation module's own protocol on the val split.

:func:`make_depth_validator` returns the ``validate(model, step) -> metrics`` callable that
:func:`umdepth.training.train` runs every ``val_every`` steps (inside ``no_grad``, eval mode, with
the training RNG forked). Per batch it predicts the scale-0 disparity, hands it with the items' GT
maps to :func:`umdepth.evaluation.evaluate_depth` (resize the disparity to the GT size, masks, crop,
median scaling, clamp, the seven errors) and merges the batches with
:func:`umdepth.evaluation.merge_results`: one implementation of the protocol, so a validation number
and an ``evaluate`` stage number on the same images are the same number.

Predictions (``predict``): the student's (teacher, lookup) pair (:func:`student_disparity`) or the
teacher's single frame (:func:`teacher_disparity`); both return ``1 / depth`` of scale 0, which for
the plain decoder equals the ``0.01 + 9.99 sigmoid`` disparity of the protocol.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn
from torch.utils.data import DataLoader, Dataset, Subset, default_collate

from umdepth.config.training import ValidationConfig
from umdepth.evaluation.depth_protocol import depth_eval_config, evaluate_depth, merge_results
from umdepth.training.student_system import StudentSystem, student_forward

__all__ = ["ValidationConfig", "student_disparity", "teacher_disparity", "make_depth_validator", "validation_subset"]

PredictFn = Callable[[nn.Module, Mapping[Any, Any]], Tensor]


def _first(batch: Mapping[Any, Any], key: Any) -> Tensor:
    try:
        return batch[key]
    except KeyError:
        raise KeyError(
            f"validation: the val items have no key {key!r} "
            "(build the val dataset with the frame ids the network needs)"
        ) from None


def student_disparity(system: StudentSystem, batch: Mapping[Any, Any], *, lookup_id: int = -1) -> Tensor:
    """(B, 1, H, W) ``1 / D`` of the student on the un-augmented (target, lookup) frames.

    A lookup frame the loader could not find (``("valid", lookup_id)`` False) gets the zero cost
    volume the student was trained with for that case (``no_pose``).
    """
    target, lookup = _first(batch, ("color", 0, 0)), _first(batch, ("color", lookup_id, 0))
    valid = batch.get(("valid", lookup_id))
    no_pose = None if valid is None else ~valid.to(device=target.device, dtype=torch.bool).reshape(-1)
    out = student_forward(
        system, target, lookup, _first(batch, ("K", 0)), lookup_offset=lookup_id, no_pose=no_pose, scales=(0,)
    )
    return 1.0 / out[0].depth


def teacher_disparity(system: nn.Module, batch: Mapping[Any, Any]) -> Tensor:
    """(B, 1, H, W) ``1 / D`` of the single-frame teacher.

    The teacher is ``system.teacher``, or ``system.depth`` of a TeacherSystem.
    """
    net = getattr(system, "teacher", None)
    net = getattr(system, "depth", None) if net is None else net
    if net is None:
        raise TypeError(f"teacher_disparity: {type(system).__name__} has no .teacher or .depth network")
    return 1.0 / net(_first(batch, ("color", 0, 0)), scales=(0,))[0].depth


def validation_subset(dataset: Dataset, max_items: int | None) -> Dataset:
    """``max_items`` items evenly spaced over ``dataset`` (all of them when None or enough)."""
    n = len(dataset)  # type: ignore[arg-type]
    if max_items is None or max_items >= n:
        return dataset
    return Subset(dataset, np.linspace(0, n - 1, max_items).round().astype(int).tolist())


def _collate(gt_key: str) -> Callable[[Sequence[Mapping[Any, Any]]], tuple[dict[Any, Any], list[np.ndarray]]]:
    def collate(items: Sequence[Mapping[Any, Any]]) -> tuple[dict[Any, Any], list[np.ndarray]]:
        missing = [i for i, it in enumerate(items) if gt_key not in it]
        if missing:
            raise KeyError(
                f"validation: val item has no GT key {gt_key!r} (KITTI raw: depth_gt='velodyne' or a GT artifact; "
                "Cityscapes: load_gt; synthetic: truth_depth)"
            )
        # GT maps differ in size between KITTI dates: keep them as a list
        gts = [np.asarray(it[gt_key], dtype=np.float32).reshape(np.asarray(it[gt_key]).shape[-2:]) for it in items]
        rest = [
            {
                k: v
                for k, v in it.items()
                if k != gt_key and not (isinstance(k, str) and k.startswith("truth_")) and k != "depth_gt"
            }
            for it in items
        ]
        return default_collate(rest), gts

    return collate


def make_depth_validator(
    dataset: Dataset,
    config: ValidationConfig | None = None,
    *,
    predict: PredictFn | None = None,
    num_workers: int = 0,
) -> Callable[[nn.Module, int], dict[str, float]]:
    """The ``validate=`` callable of :func:`umdepth.training.train` for a depth val split.

    Args:
        dataset: val items (no augmentation) carrying ``config.gt_key`` and the frames ``predict`` reads.
        config: protocol, GT key, subset size, batch size, network.
        predict: ``(model, batch) -> (B, 1, H, W) disparity``; default by ``config.network``
            (:func:`student_disparity` / :func:`teacher_disparity`).
        num_workers: DataLoader processes.

    Returns:
        ``validate(model, step) -> {abs_rel, sq_rel, rmse, rmse_log, a1, a2, a3, ratio_median, n_images}``.
    """
    cfg = config or ValidationConfig()
    cfg.validate()
    eval_cfg = depth_eval_config(cfg.protocol, median_scaling=cfg.median_scaling)
    if predict is None:
        predict = (
            (lambda m, b: student_disparity(m, b, lookup_id=cfg.lookup_id))
            if cfg.network == "student"
            else teacher_disparity
        )  # type: ignore[assignment]
    subset = validation_subset(dataset, cfg.max_items)
    loader = DataLoader(
        subset, batch_size=cfg.batch_size, shuffle=False, num_workers=num_workers, collate_fn=_collate(cfg.gt_key)
    )

    def validate(model: nn.Module, step: int) -> dict[str, float]:
        from umdepth.training.loop import to_device

        device = next(model.parameters()).device
        results = []
        for batch, gts in loader:
            disp = predict(model, to_device(batch, device))  # type: ignore[misc]
            results.append(evaluate_depth(gts, disp.detach().float().cpu().numpy()[:, 0], eval_cfg))
        merged = merge_results(results)
        return {**merged.metrics, "ratio_median": merged.ratio_median, "n_images": float(merged.n_images)}

    return validate
