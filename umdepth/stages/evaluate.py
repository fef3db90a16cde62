"""The evaluation stages: ``evaluate@<model>``, ``evaluate_student@<seed>``, ``evaluate_baseline@<name>-<seed>``,
``evaluate_ablation@<row>-<seed>`` (+ extra resolutions). One model each; outputs in
``artifacts/evaluate/<model>[@seed<k>]/`` with the schema of :mod:`umdepth.reporting.mapping`:

- depth models: ``metrics.json`` (the protocol means of :func:`umdepth.evaluation.evaluate_depth` on
  the test split, ``regions`` from the synthetic truth artifact, ``uncertainty`` (AUSE / AURG) where
  the network predicts sigma^2, ``motion_mask`` (agreement of M_flow with the truth's moving
  objects, below), and the provenance keys ``dataset``, ``resolution``, ``profile``, ``seed``,
  ``params_hash``, ``git_commit``, ``protocol``, ``gt_path``) and ``predictions.npz`` (for the
  figures: the first ``evaluation.figure_images`` disparities with ``names`` and ``image_paths``;
  for a network with an uncertainty head also sigma^2 ``uncert``, the refinement mask ``refine_mask``
  M_u of eq. (20) where the decoder refines, and the split's mean sparsification curves
  ``sparse_fractions`` / ``sparse_curve_<m>`` / ``sparse_oracle_<m>``);
- students trained with the motion mask (objective term ``triplet``): on the test split (the figure images'
  maps stored), the motion mask M_flow of eqs. (10)-(12) as training builds it (the run's own flow provider
  and floor, the student's teacher depth and pose net), stored as ``motion_mask``, ``motion_valid``,
  ``flow_residual`` (||F - F_hat||, float16), ``motion_tau``, and, where the synthetic truth exists,
  ``truth_dynamic`` (the truth's moving objects at the network size) with the pooled agreement
  (IoU / precision / recall) in ``metrics.json["motion_mask"]``;
- ``metrics.json["mechanisms"]`` (the report's Mechanisms section, :mod:`umdepth.reporting.mechanisms_table`):
  ``motion.<source>`` the same agreement of M_flow per flow source, ``run`` (the run's provider, as
  ``motion_mask``) and ``oracle`` (the truth sidecar's flow to frame -1, resized), both under the run's rule
  and floor with the teacher's depth and pose, and ``truth_run`` / ``truth_oracle``, the same two flows with
  the true depth and pose (the upper bound of the flow source and rule; synthetic KITTI raw), all over the
  whole test split (``motion.skipped``: why a source is missing); ``refine``
  (decoders that refine): Abs Rel of D_pre (eq. (19)) and of the refined D (eq. (22)) on the M_u pixels,
  each median-scaled by the protocol (:func:`umdepth.evaluation.mechanisms.refinement_effect`);
  ``uncertainty.pre`` / ``.post`` (an uncertainty head): AUSE / AURG of sigma^2 on D_pre and on D;
- pose models (``odometry``, ``odometry_teacher``): ``odometry.json`` (one entry per test sequence,
  :func:`umdepth.evaluation.evaluate_odometry`, + provenance) and ``trajectories/<NN>_pred.txt`` /
  ``<NN>_gt.txt``.

The network is rebuilt from the weights file alone (its stored model description), so an
evaluation scores exactly what ``umdepth predict`` would run. ``params_hash`` / ``git_commit`` /
``seed`` are the *training run's* (from the weights), so a report row names the run it measured.
"""

from __future__ import annotations

import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from umdepth.atomic import save_npz, write_json
from umdepth.config import Params
from umdepth.evaluation.mechanisms import comoving_mask, mask_agreement, refinement_effect, resize_mask
from umdepth.stages.common import cityscapes_test_dataset, kitti_split_dataset, manifest_of
from umdepth.stages.runs import ModelSource, evaluate_dir, model_source, prepare_dir
from umdepth.tracking import git_commit, start_run

__all__ = [
    "run_evaluate",
    "DATASET_LABELS",
    "dataset_label",
    "predict_split",
    "SplitPrediction",
    "motion_maps",
    "mask_agreement",
    "resize_mask",
]

#: The dataset named on a report row: (prepared dataset, source) -> label.
DATASET_LABELS: dict[tuple[str, str], str] = {
    ("kitti_raw", "synthetic"): "synthetic-KITTI",
    ("kitti_raw", "real"): "KITTI Eigen",
    ("cityscapes", "synthetic"): "synthetic-Cityscapes",
    ("cityscapes", "real"): "Cityscapes",
    ("odometry", "synthetic"): "synthetic-KITTI-Odometry",
    ("odometry", "real"): "KITTI Odometry",
}
_PREPARED = {"kitti": "kitti_raw", "cityscapes": "cityscapes", "odometry": "odometry"}


def dataset_label(dataset: str) -> str:
    """The label of the prepared ``dataset`` (from its manifest's source, not from params)."""
    m = manifest_of(_PREPARED[dataset])
    return DATASET_LABELS.get((m["dataset"], m["source"]), f"{m['source']}-{m['dataset']}")


def _relative(path: str | os.PathLike[str]) -> str:
    """A path relative to the working directory (the repository root under DVC) when inside it."""
    p = Path(path).resolve()
    try:
        return str(p.relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(p)


def _device(name: str) -> torch.device:
    from umdepth.training.loop import resolve_device

    return resolve_device(name)


def _load_system(src: ModelSource, device: torch.device) -> tuple[Any, dict[str, Any], dict[str, Any]]:
    """(module in eval mode, its model description, the weights file's metadata)."""
    from umdepth.training.checkpoint import load_weights
    from umdepth.training.student_system import description_of, system_from_description

    path = src.run.weights
    if not path.is_file():
        raise FileNotFoundError(f"{path}: weights of {src.model} not found (run `dvc repro {src.run.stage}`)")
    data = load_weights(path)
    description = description_of(data, str(path))
    system = system_from_description(description)
    system.load_state_dict(data["model"], strict=True)
    meta = {k: v for k, v in data.items() if k != "model"}
    return system.to(device).eval(), description, meta


@dataclass(frozen=True)
class SplitPrediction:
    """What :func:`predict_split` returns (N test items, scale 0, the network's size h x w).

    Attributes:
        disp: (N, h, w) float32 disparities ``1 / D``.
        variance: (N, h, w) float32 sigma^2 = exp(log_var) of eq. (16); None without an uncertainty head.
        refine_mask: (N, h, w) bool M_u of eq. (20); None where the decoder does not refine.
        disp_pre: (N, h, w) float32 ``1 / D_pre`` (eq. (19), before the refinement); None where the decoder
            does not refine (then ``disp`` is already D_pre's).
    """

    disp: np.ndarray
    variance: np.ndarray | None = None
    refine_mask: np.ndarray | None = None
    disp_pre: np.ndarray | None = None


@torch.no_grad()
def predict_split(
    system: Any, dataset: Any, network: str, *, batch_size: int, device: torch.device, lookup_id: int = -1
) -> SplitPrediction:
    """Disparities ``1 / D`` at scale 0 of every item, and sigma^2 / M_u / ``1 / D_pre`` where the student returns them.

    The same predictions as training-time validation (:mod:`umdepth.training.validation`): the
    student reads the un-augmented (target, lookup) pair; a missing lookup frame gets the zero cost
    volume.
    """
    from torch.utils.data import DataLoader

    from umdepth.training.loop import to_device
    from umdepth.training.student_system import student_forward
    from umdepth.training.validation import teacher_disparity

    disps: list[np.ndarray] = []
    variances: list[np.ndarray] = []
    masks: list[np.ndarray] = []
    pres: list[np.ndarray] = []
    loader = DataLoader(dataset, batch_size=batch_size, shuffle=False, collate_fn=_collate)
    for batch in loader:
        batch = to_device(batch, device)
        if network == "teacher":
            disps.append(teacher_disparity(system, batch).float().cpu().numpy()[:, 0])
            continue
        target, lookup = batch[("color", 0, 0)], batch[("color", lookup_id, 0)]
        valid = batch.get(("valid", lookup_id))
        no_pose = None if valid is None else ~valid.to(dtype=torch.bool).reshape(-1)
        out = student_forward(
            system, target, lookup, batch[("K", 0)], lookup_offset=lookup_id, no_pose=no_pose, scales=(0,)
        )
        disps.append((1.0 / out[0].depth).float().cpu().numpy()[:, 0])
        if out[0].log_var is not None:
            variances.append(torch.exp(out[0].log_var).float().cpu().numpy()[:, 0])
        if out[0].uncertainty_mask is not None:
            masks.append(out[0].uncertainty_mask.cpu().numpy()[:, 0] > 0.5)
            if out[0].depth_pre is not None:
                pres.append((1.0 / out[0].depth_pre).float().cpu().numpy()[:, 0])
    disp = np.concatenate(disps) if disps else np.zeros((0, 1, 1), np.float32)
    return SplitPrediction(
        disp,
        np.concatenate(variances) if variances else None,
        np.concatenate(masks) if masks else None,
        np.concatenate(pres) if pres else None,
    )


def _collate(items: list[dict[Any, Any]]) -> Any:
    # GT and truth maps are not batched: their sizes need not match the network's.
    keep = [
        {k: v for k, v in it.items() if k != "depth_gt" and not (isinstance(k, str) and k.startswith("truth_"))}
        for it in items
    ]
    return torch.utils.data.default_collate(keep)


@torch.no_grad()
def motion_maps(
    system: Any,
    batch: dict[Any, Any],
    flow: torch.Tensor,
    *,
    source_id: int = -1,
    min_threshold: float | None = None,
    rule: str = "paper",
    relative_stds: float = 2.0,
) -> dict[str, torch.Tensor]:
    """M_flow of eqs. (10)-(12) for a batch, built as the student's training step builds it.

    The rigid flow F_hat_{t->s} (eq. (11)) comes from the student system's teacher depth and shared
    pose net on the un-augmented frames; pixels whose rigid flow leaves the image, and items whose
    frame ``source_id`` is missing (``("valid", source_id)`` False), are excluded from tau's mean
    and never marked moving (:func:`umdepth.losses.rigid_motion`, which the training step uses too).

    Args:
        system: a :class:`umdepth.training.student_system.StudentSystem` in eval mode.
        batch: items with ``("color", 0, 0)``, ``("color", source_id, 0)``, ``("K", 0)``, ``("inv_K", 0)``.
        flow: (B, 2, H, W) optical flow F_{t->s} of eq. (10), pixels, on the network's grid.
        source_id: the frame of the flow (the run's ``student_step.flow_source``).
        min_threshold: the run's ``student_step.motion_min_threshold`` (None: no floor).
        rule: the run's ``student_step.motion_threshold`` (eq. (12): ``"paper"`` or ``"relative"``).
        relative_stds: the run's ``student_step.motion_relative_stds`` (``k`` of the relative rule).

    Returns:
        ``mask`` (B, 1, H, W) bool (True = moving), ``valid`` (B, 1, H, W) bool, ``residual``
        (B, 1, H, W) ||F - F_hat|| in pixels, ``tau`` (B,) the threshold of eq. (12).
    """
    from umdepth.losses.motion import rigid_motion
    from umdepth.models.pose import pose_source_from_target

    target, source = batch[("color", 0, 0)], batch[("color", source_id, 0)]
    depth = system.teacher(target)[0].depth
    pose = pose_source_from_target(system.pose, target, source, source_id)
    m = rigid_motion(
        flow,
        depth,
        batch[("K", 0)],
        batch[("inv_K", 0)],
        pose,
        item_valid=batch.get(("valid", source_id)),
        min_threshold=min_threshold,
        rule=rule,
        relative_stds=relative_stds,
    )
    return {"mask": m.mask, "valid": m.valid, "residual": m.residual, "tau": m.tau}


def _run_flow_settings(meta: dict[str, Any], params: Params) -> tuple[Any, str, int, float | None, str, float] | None:
    """(flow config, flow resolution, flow source id, motion floor, threshold rule, its k) of the run.

    None: no motion mask in its training. A run stored before the rule existed used the paper's.
    """
    from umdepth.models.flow.base import FlowConfig
    from umdepth.schema import from_dict

    config = meta.get("config") or {}
    terms = (config.get("objective") or {}).get("terms") or ()
    if "triplet" not in terms:
        return None
    flow = config.get("flow") or {}
    provider = (
        from_dict(FlowConfig, flow["provider"], "model.pt config.flow.provider")
        if flow.get("provider")
        else params.models.flow
    )
    resolution = str((flow.get("cache") or {}).get("resolution", params.flow_cache.resolution))
    step = config.get("student_step") or {}
    rule, k = str(step.get("motion_threshold", "paper")), float(step.get("motion_relative_stds", 2.0))
    return provider, resolution, int(step.get("flow_source", -1)), step.get("motion_min_threshold"), rule, k


def _oracle_flow(ds: Any, index: int, source_id: int, h: int, w: int) -> tuple[np.ndarray | None, str]:
    """The truth sidecar's flow F_{t->s} of test item ``index`` at the network size (vectors scaled), or why not.

    The sidecars hold the flow to the previous frame only, so another ``source_id`` (or a dataset without
    KITTI-raw split lines) has no oracle flow.
    """
    from umdepth.data.splits import SIDE_TO_CAMERA
    from umdepth.data.synthetic.truth import TruthError, kitti_truth_path, load_frame_truth
    from umdepth.training.flow_cache import resize_flow

    if source_id != -1:
        return None, f"the truth holds the flow to frame -1 only, the run's flow source is {source_id}"
    from umdepth.data.splits import SplitLine

    lines, root = getattr(ds, "lines", None), getattr(ds, "root", None)
    if lines is None or root is None or not isinstance(lines[index], SplitLine):  # Cityscapes lines: no oracle here
        return None, "no KITTI-raw split lines to find the truth sidecars"
    ln = lines[index]
    path = kitti_truth_path(root, ln.folder, ln.frame, SIDE_TO_CAMERA[ln.side])
    try:
        truth = load_frame_truth(path)
    except (OSError, TruthError) as exc:
        return None, f"{path}: {exc}"
    if truth.flow is None:
        return None, f"{path}: no flow to the previous frame (a drive's first frame, or truth_flow: false)"
    return resize_flow(truth.flow, h, w), ""


def _truth_frames(ds: Any, n: int) -> tuple[list[Any] | None, str]:
    """The first ``n`` test items as :class:`umdepth.evaluation.mechanisms.MotionFrame` (true flow to frame -1,
    depth, moving mask, intrinsics and pose at the rendered size), or None and why not.

    They need a synthetic KITTI-raw layout: the split lines, the sidecars with flow, the calibration and OXTS.
    """
    from umdepth.data.splits import SplitLine
    from umdepth.data.synthetic.truth import TruthError
    from umdepth.evaluation.mechanisms import layout_frames

    lines, root = getattr(ds, "lines", None), getattr(ds, "root", None)
    if lines is None or root is None or not all(isinstance(ln, SplitLine) for ln in lines[:n]):
        return None, "no KITTI-raw split lines to find the truth sidecars, calibration and poses"
    try:
        return layout_frames(root, lines[:n]), ""
    except (OSError, KeyError, ValueError, TruthError) as exc:
        return None, f"the true flow, depth and pose could not be read: {exc}"


def _truth_geometry_bound(
    frames: list[Any] | None,
    frames_why: str,
    h: int,
    w: int,
    flow_cfg: Any,
    resolution: str,
    source_id: int,
    floor: Any,
    rule: str,
    k: float,
    run_flow: np.ndarray | None = None,
) -> tuple[dict[str, Any], dict[str, str]]:
    """M_flow (eq. (12)) of ``frames`` with the *true* depth and pose: the upper bound of the run's flow and of
    the oracle flow under the run's rule (:func:`umdepth.evaluation.mechanisms.motion_mechanisms`).

    Args:
        frames, frames_why: :func:`_truth_frames`' result.
        h, w: the network size; flow_cfg, resolution, source_id, floor, rule, k: the run's flow settings.
        run_flow: (N, h, w, 2) the run's flow of these frames, if the caller computed it (else computed here).

    Returns:
        ``({"truth_run": agreement, "truth_oracle": agreement}, {source: why it is missing})``; the run's
        flow needs the DIS provider.
    """
    from umdepth.evaluation.mechanisms import motion_mechanisms

    if source_id != -1:
        why = f"the truth holds the flow to frame -1 only, the run's flow source is {source_id}"
        return {}, {"truth_run": why, "truth_oracle": why}
    if not frames:
        return {}, {"truth_run": frames_why, "truth_oracle": frames_why}
    run_source = f"dis_{resolution}" if flow_cfg.method == "dis" else None
    result = motion_mechanisms(
        frames,
        h,
        w,
        flow_sources=("oracle",) if run_source is None else (run_source, "oracle"),
        rules=(rule,),
        dis_preset=getattr(flow_cfg, "dis_preset", "medium"),
        min_threshold=floor,
        relative_stds=k,
        flows={run_source: run_flow} if run_source is not None and run_flow is not None else None,
    )
    out: dict[str, Any] = {}
    for row in result["rows"]:
        name = "truth_oracle" if row["flow"] == "oracle" else "truth_run"
        out[name] = {
            **{key: v for key, v in row.items() if key not in ("flow", "rule")},
            "flow_provider": "truth" if row["flow"] == "oracle" else row["flow"],
            "flow_epe_static": result["flow_error"][row["flow"]]["epe_static"],
            "flow_epe_moving": result["flow_error"][row["flow"]]["epe_moving"],
        }
    skipped = {} if run_source else {"truth_run": f"the bound covers DIS flow only, the run's is {flow_cfg.method!r}"}
    return out, skipped


def _motion_arrays(
    params: Params,
    src: ModelSource,
    system: Any,
    meta: dict[str, Any],
    n: int,
    h: int,
    w: int,
    device: torch.device,
    truth_dynamic: np.ndarray | None,
    *,
    keep: int | None = None,
    truth_frames: tuple[list[Any] | None, str] | None = None,
) -> tuple[dict[str, np.ndarray], dict[str, Any] | None, dict[str, Any]]:
    """The motion-mask arrays of the first ``keep`` test items, the agreement of the first ``n`` with the truth,
    and per flow source.

    Returns:
        (arrays for ``predictions.npz`` (the first ``keep`` items; default ``n``), the run flow's agreement
        (``metrics.json["motion_mask"]``), the agreement of M_flow per flow source: ``run`` and ``oracle`` under
        the run's rule and floor with the teacher's depth and pose, ``truth_run`` and ``truth_oracle`` with the
        true depth and pose (:func:`_truth_geometry_bound`, KITTI only); a source that cannot be computed is
        left out, with the reason under ``"skipped"``). ``truth_frames``: :func:`_truth_frames` of the split
        if the caller read them (default: read here).
    """
    from umdepth.data.images import resize_image
    from umdepth.models.flow import build_flow_provider
    from umdepth.training.flow_cache import resize_flow
    from umdepth.training.loop import to_device

    settings = _run_flow_settings(meta, params)
    if settings is None or n == 0:
        return {}, None, {}
    flow_cfg, resolution, source_id, floor, rule, k = settings
    provider = None
    skipped: dict[str, str] = {}
    if flow_cfg.method == "oracle":
        print(
            f"evaluate {src.artifact}: motion mask of the run's flow not computed "
            "(the oracle flow provider needs the synthetic truth's flow per frame pair)"
        )
        skipped["run"] = "the run's flow provider is the oracle (see the oracle source)"
    else:
        provider = build_flow_provider(flow_cfg)
    if provider is None and truth_dynamic is None:
        return {}, None, {}
    frames = (0, source_id)
    if src.dataset == "kitti":
        ds = kitti_split_dataset("test", height=h, width=w, frame_ids=frames, with_gt=False)
    else:
        ds = cityscapes_test_dataset(height=h, width=w, frame_ids=frames)

    def maps_of(batch: Any, flow: np.ndarray) -> dict[str, np.ndarray]:
        maps = motion_maps(
            system,
            batch,
            torch.from_numpy(flow.transpose(2, 0, 1).copy())[None].to(device),
            source_id=source_id,
            min_threshold=floor,
            rule=rule,
            relative_stds=k,
        )
        return {
            "mask": maps["mask"][0, 0].cpu().numpy(),
            "valid": maps["valid"][0, 0].cpu().numpy(),
            "residual": maps["residual"][0, 0].cpu().numpy(),
            "tau": np.float32(maps["tau"][0]),
        }

    run: list[dict[str, np.ndarray]] = []
    run_flows: list[np.ndarray] = []
    oracle: list[dict[str, np.ndarray]] | None = [] if truth_dynamic is not None else None
    for i in range(n):
        batch = to_device(_collate([ds[i]]), device)
        if provider is not None:
            raw, _ = ds.load_frames(i)
            if raw.get(source_id) is None:
                raw[source_id] = raw[0]  # a blank neighbour: the item's ("valid", f) is False, the mask empty
            # The flow cache's rule: the provider sees the network-size frames ("train") or the frames as read.
            pair = [
                np.ascontiguousarray(resize_image(raw[f], h, w)) if resolution == "train" else raw[f]
                for f in (0, source_id)
            ]
            run_flows.append(resize_flow(provider(pair[0], pair[1]), h, w))
            run.append(maps_of(batch, run_flows[-1]))
        if oracle is not None:
            true_flow, why = _oracle_flow(ds, i, source_id, h, w)
            if true_flow is None:
                oracle, skipped["oracle"] = None, why
            else:
                oracle.append(maps_of(batch, true_flow))
    keep = n if keep is None else min(keep, n)
    arrays: dict[str, np.ndarray] = {}
    if run:
        arrays = {
            "motion_mask": np.stack([m["mask"] for m in run[:keep]]),
            "motion_valid": np.stack([m["valid"] for m in run[:keep]]),
            "flow_residual": np.stack([m["residual"] for m in run[:keep]]).astype(np.float16),
            "motion_tau": np.asarray([m["tau"] for m in run[:keep]], np.float32),
        }
    agreement = None
    sources: dict[str, Any] = {}
    if truth_dynamic is not None:
        truth = resize_mask(truth_dynamic[:n], h, w)
        settings_keys = {
            "flow_source": source_id,
            "min_threshold": floor,
            "rule": rule,
            "relative_stds": k,
            "depth_pose": "teacher",
            "images": f"the first {n} test items",
        }
        if run:
            arrays["truth_dynamic"] = truth[:keep]
            mask, valid = np.stack([m["mask"] for m in run]), np.stack([m["valid"] for m in run])
            agreement = {
                **mask_agreement(mask, truth, valid),
                "flow_provider": str(getattr(provider, "name", flow_cfg.method)),
                **settings_keys,
            }
            sources["run"] = agreement
        if oracle:
            mask, valid = np.stack([m["mask"] for m in oracle]), np.stack([m["valid"] for m in oracle])
            sources["oracle"] = {**mask_agreement(mask, truth, valid), "flow_provider": "truth", **settings_keys}
        if src.dataset == "kitti":
            got, got_why = _truth_frames(ds, n) if truth_frames is None else truth_frames
            bound, why = _truth_geometry_bound(
                got,
                got_why,
                h,
                w,
                flow_cfg,
                resolution,
                source_id,
                floor,
                rule,
                k,
                np.stack(run_flows) if run else None,
            )
            for name, agreement_of in bound.items():
                sources[name] = {**agreement_of, **settings_keys, "depth_pose": "truth"}
            skipped.update(why)
        if skipped:
            sources["skipped"] = skipped
    return arrays, agreement, sources


def _names(dataset: Any) -> list[str]:
    from umdepth.training.flow_cache import item_name

    return [item_name(dataset, i) for i in range(len(dataset))]


def _provenance(params: Params, src: ModelSource, description: dict[str, Any], meta: dict[str, Any]) -> dict[str, Any]:
    config = meta.get("config") or {}
    train = config.get("train") or {}
    return {
        "model": src.model,
        "network": src.network,
        "dataset": dataset_label(src.dataset),
        "resolution": [int(description["width"]), int(description["height"])],
        "profile": params.profile,
        "seed": train.get("seed", src.run.seed),
        "params_hash": meta.get("params_hash"),
        "git_commit": meta.get("git_commit"),
        "train_stage": meta.get("stage"),
        "train_step": meta.get("step"),
        "evaluated_at_commit": git_commit(),
    }


def _evaluate_depth(params: Params, src: ModelSource, out: Path, device: torch.device) -> dict[str, Any]:
    from umdepth.data.synthetic.truth import load_truth_artifact
    from umdepth.evaluation import evaluate_depth, evaluate_uncertainty, region_depth_metrics
    from umdepth.evaluation.cli import json_ready, load_gt
    from umdepth.evaluation.depth_protocol import depth_config_from_dict

    ev = params.evaluation
    system, description, meta = _load_system(src, device)
    h, w, lookup = int(description["height"]), int(description["width"]), int(description.get("lookup_offset", -1))
    frames = (0,) if src.network == "teacher" else (0, lookup)
    prepared = _PREPARED[src.dataset]
    m = manifest_of(prepared)
    if src.dataset == "kitti":
        ds = kitti_split_dataset("test", height=h, width=w, frame_ids=frames, with_gt=False)
        gt_path = prepare_dir(prepared) / m["gt"]["test"]
    else:
        ds = cityscapes_test_dataset(height=h, width=w, frame_ids=frames)
        gt_path = prepare_dir(prepared) / m["gt"]["test"]
    cfg = ev.depth_config(src.dataset)  # type: ignore[arg-type]
    names = _names(ds)
    gt = load_gt(gt_path)
    if tuple(getattr(gt, "names", names)) != tuple(names):
        raise ValueError(f"{gt_path}: its maps are not in the order of the test split ({len(names)} items)")
    pred = predict_split(system, ds, src.network, batch_size=ev.batch_size, device=device, lookup_id=lookup)
    disp, var = pred.disp, pred.variance
    result = evaluate_depth(gt, disp, cfg)
    metrics: dict[str, Any] = {
        **result.to_dict(),
        **_provenance(params, src, description, meta),
        "gt_path": _relative(gt_path),
    }
    curves: dict[str, np.ndarray] = {}
    mechanisms: dict[str, Any] = {}
    if pred.disp_pre is not None and pred.refine_mask is not None:
        mechanisms["refine"] = {
            **refinement_effect(gt, pred.disp_pre, disp, pred.refine_mask, cfg),
            "protocol": cfg.protocol,
            "images": "test split",
        }
    if var is not None and ev.uncertainty:
        unc = evaluate_uncertainty(gt, disp, var, cfg, ev.sparsification)
        keys = ("ause_abs_rel", "aurg_abs_rel", "ause_rmse", "aurg_rmse", "n_images")
        metrics["uncertainty"] = {k: unc[k] for k in keys}
        # sigma^2 ranks the errors of D_pre too: without refinement D is D_pre and the two are one computation
        pre = unc if pred.disp_pre is None else evaluate_uncertainty(gt, pred.disp_pre, var, cfg, ev.sparsification)
        mechanisms["uncertainty"] = {
            "pre": {k: pre[k] for k in keys},
            "post": {k: unc[k] for k in keys},
            "refined": pred.disp_pre is not None,
        }
        # the split's mean sparsification curves, for the uncertainty figure (lists would clutter DVC's metrics)
        curves["sparse_fractions"] = np.asarray(unc["fractions"], np.float32)
        for k, v in unc.items():
            if k.startswith(("curve_", "oracle_")) and len(v):
                curves[f"sparse_{k}"] = np.asarray(v, np.float32)
    truth = None
    if m.get("truth"):
        truth = load_truth_artifact(prepare_dir(prepared) / m["truth"])
        if tuple(str(n) for n in truth["names"]) != tuple(names):
            raise ValueError(f"{prepare_dir(prepared) / m['truth']}: its frames are not the test split's")
    # the true flow, depth and pose of the split (synthetic KITTI raw): the co-moving region, the M_flow bound
    truth_frames: tuple[list[Any] | None, str] = (None, "no synthetic KITTI-raw truth")
    comoving = None
    if truth is not None and src.dataset == "kitti":
        truth_frames = _truth_frames(ds, len(names))
        if truth_frames[0] is not None:
            comoving = np.stack([comoving_mask(f) for f in truth_frames[0]])
            if comoving.shape != truth["dynamic"].shape:
                print(f"evaluate {src.artifact}: co-moving masks {comoving.shape} are not the truth's; region left out")
                comoving = None
    if ev.per_region and truth is not None:
        # dense truth: no crop, the protocol's range, scaling and top-fraction (Cityscapes' bonnet)
        dense = depth_config_from_dict(
            {
                "protocol": "dense",
                "min_depth": cfg.min_depth,
                "max_depth": cfg.max_depth,
                "median_scaling": cfg.median_scaling,
                "gt_keep_top": cfg.gt_keep_top,
            },
            "evaluation",
        )
        metrics["regions"] = region_depth_metrics(
            truth["depth"], disp, truth["dynamic"], truth["sky"], truth["textureless"], dense, ev.regions, comoving
        )
        metrics["regions_protocol"] = "dense"
    n_fig = min(ev.figure_images, len(names))
    arrays: dict[str, np.ndarray] = {
        "disp": disp[:n_fig].astype(np.float32),
        "names": np.asarray(names[:n_fig], dtype=str),
        "image_paths": np.asarray([_relative(ds.frame_path(i, 0)) for i in range(n_fig)], dtype=str),
    }
    if var is not None:
        arrays["uncert"] = var[:n_fig].astype(np.float32)
    if pred.refine_mask is not None:
        arrays["refine_mask"] = pred.refine_mask[:n_fig]
    if comoving is not None:  # the dense truth of the figure images, for the co-moving figure
        arrays["truth_comoving"] = comoving[:n_fig]
        depth = truth["depth"][:n_fig]
        arrays["truth_depth"] = np.where(np.isfinite(depth) & (depth < 6e4), depth, np.inf).astype(np.float16)
    arrays.update(curves)
    if src.network == "student":
        # M_flow is scored on the whole split; predictions.npz keeps the figure images' maps
        motion, agreement, sources = _motion_arrays(
            params,
            src,
            system,
            meta,
            len(names),
            h,
            w,
            device,
            None if truth is None else truth["dynamic"],
            keep=n_fig,
            truth_frames=truth_frames,
        )
        arrays.update(motion)
        if agreement is not None:
            metrics["motion_mask"] = agreement
        if sources:
            mechanisms["motion"] = sources
    if mechanisms:
        metrics["mechanisms"] = mechanisms
    save_npz(out / "predictions.npz", **arrays)
    metrics = json_ready(metrics)
    write_json(out / "metrics.json", metrics)
    return metrics


def _pose_net_of(src: ModelSource, device: torch.device) -> tuple[Any, int, int]:
    """The pose net of a run and its training size."""
    if src.model == "odometry":
        from umdepth.training.checkpoint import load_weights
        from umdepth.training.student_system import description_of, load_pose_net

        net = load_pose_net(src.run.directory / "pose_net.pt", map_location=device)
        description = description_of(load_weights(src.run.weights), str(src.run.weights))
        return net, int(description["height"]), int(description["width"])
    system, description, _ = _load_system(src, device)
    return system.pose, int(description["height"]), int(description["width"])


def _evaluate_odometry(params: Params, src: ModelSource, out: Path, device: torch.device) -> dict[str, Any]:
    from umdepth.evaluation.cli import json_ready
    from umdepth.training.checkpoint import load_weights
    from umdepth.training.odometry_inference import evaluate_trajectories, write_trajectories

    m = manifest_of("odometry")
    traj = out / "trajectories"
    if traj.exists():
        shutil.rmtree(traj)
    pred_dir = src.run.directory / "trajectories"
    if src.model == "odometry" and all((pred_dir / f"{int(s):02d}.txt").is_file() for s in m["test_sequences"]):
        preds = {int(s): pred_dir / f"{int(s):02d}.txt" for s in m["test_sequences"]}  # written by train_odometry
    else:
        net, h, w = _pose_net_of(src, device)
        preds = write_trajectories(
            net,
            m["dataset_root"],
            m["test_sequences"],
            h,
            w,
            out / ".pred",
            device=device,
            img_ext=m.get("img_ext", "png"),
        )
    results = evaluate_trajectories(m["dataset_root"], preds, params.evaluation.odometry)
    for seq, path in preds.items():
        key = f"{int(seq):02d}"
        traj.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(path, traj / f"{key}_pred.txt")
        shutil.copyfile(prepare_dir("odometry") / m["gt_poses"][key], traj / f"{key}_gt.txt")
    shutil.rmtree(out / ".pred", ignore_errors=True)
    data = load_weights(src.run.weights)
    description = (data.get("config") or {}).get("model") or {}
    meta = {k: v for k, v in data.items() if k != "model"}
    metrics = json_ready({**results, **_provenance(params, src, description, meta)})
    write_json(out / "odometry.json", metrics)
    return metrics


def run_evaluate(params: Params, model: str, *, seed: int | None = None) -> dict[str, Any]:
    """Evaluate one report model (see the module docstring); returns what was written."""
    src = model_source(model, seed)
    out = evaluate_dir(src.artifact)
    out.mkdir(parents=True, exist_ok=True)
    device = _device(params.evaluation.device)
    stage_tags = {"umdepth.model": model, "umdepth.artifact": src.artifact, "umdepth.profile": params.profile}
    if seed is not None:
        stage_tags["umdepth.seed"] = seed
    from umdepth.schema import to_dict

    with start_run(
        params.tracking,
        stage=f"evaluate@{src.artifact}",
        params={"evaluation": to_dict(params.evaluation), "model": model, "seed": seed},
        tags=stage_tags,
    ) as tracker:
        if src.network == "pose":
            metrics = _evaluate_odometry(params, src, out, device)
            flat = {
                f"{s}/{k}": metrics[s][k]
                for s in metrics
                if isinstance(metrics.get(s), dict) and "t_err" in metrics[s]
                for k in ("t_err", "r_err", "ate")
                if isinstance(metrics[s].get(k), (int, float))
            }
            tracker.log_artifact(out / "odometry.json")
            summary = ", ".join(f"{k} {v:.3f}" for k, v in flat.items())
        else:
            metrics = _evaluate_depth(params, src, out, device)
            flat = {
                k: metrics[k]
                for k in ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")
                if isinstance(metrics.get(k), (int, float))
            }
            for region, values in (metrics.get("regions") or {}).items():
                if isinstance(values.get("abs_rel"), (int, float)):
                    flat[f"regions/{region}/abs_rel"] = values["abs_rel"]
            for k, v in (metrics.get("uncertainty") or {}).items():
                if isinstance(v, (int, float)):
                    flat[f"uncertainty/{k}"] = v
            tracker.log_artifact(out / "metrics.json")
            summary = f"abs_rel {flat.get('abs_rel', float('nan')):.4f}, rmse {flat.get('rmse', float('nan')):.4f}"
        tracker.log_metrics(flat)
        tracker.set_tags(
            {
                "umdepth.dataset": metrics.get("dataset", ""),
                "umdepth.resolution": "x".join(str(v) for v in metrics.get("resolution") or []),
            }
        )
    print(f"evaluate {src.artifact} ({src.network}, {metrics.get('dataset')}): {summary} -> {out}")
    return metrics
