"""The evaluation stages: ``evaluate@<model>``, ``evaluate_student@<seed>``, ``evaluate_baseline@<name>-<seed>``,
``evaluate_ablation@<row>-<seed>`` (+ extra resolutions). One model each; outputs in
``artifacts/evaluate/<model>[@seed<k>]/`` with the schema of :mod:`umdepth.reporting.mapping`:

- depth models: ``metrics.json`` (the protocol means of :func:`umdepth.evaluation.evaluate_depth` on
  the test split, ``regions`` from the synthetic truth artifact, ``uncertainty`` (AUSE / AURG) where
  the network predicts sigma^2, and the provenance keys ``dataset``, ``resolution``, ``profile``,
  ``seed``, ``params_hash``, ``git_commit``, ``protocol``, ``gt_path``) and ``predictions.npz`` (the
  first ``evaluation.figure_images`` disparities with ``names`` and ``image_paths``, for the figures);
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
from pathlib import Path
from typing import Any

import numpy as np
import torch

from umdepth.atomic import save_npz, write_json
from umdepth.config import Params
from umdepth.stages.common import cityscapes_test_dataset, kitti_split_dataset, manifest_of
from umdepth.stages.runs import ModelSource, evaluate_dir, model_source, prepare_dir
from umdepth.tracking import git_commit, start_run

__all__ = ["run_evaluate", "DATASET_LABELS", "dataset_label", "predict_split"]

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


@torch.no_grad()
def predict_split(system: Any, dataset: Any, network: str, *, batch_size: int, device: torch.device, lookup_id: int = -1) -> tuple[np.ndarray, np.ndarray | None]:
    """(N, H, W) disparities ``1 / D`` at scale 0 (and sigma^2 for a student with an uncertainty head).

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
    keep = lambda it: {k: v for k, v in it.items() if k != "depth_gt" and not (isinstance(k, str) and k.startswith("truth_"))}  # noqa: E731
    loader = DataLoader(dataset, batch_size=batch_size, shuffle=False, collate_fn=lambda items: torch.utils.data.default_collate([keep(i) for i in items]))
    for batch in loader:
        batch = to_device(batch, device)
        if network == "teacher":
            disps.append(teacher_disparity(system, batch).float().cpu().numpy()[:, 0])
            continue
        target, lookup = batch[("color", 0, 0)], batch[("color", lookup_id, 0)]
        valid = batch.get(("valid", lookup_id))
        no_pose = None if valid is None else ~valid.to(dtype=torch.bool).reshape(-1)
        out = student_forward(system, target, lookup, batch[("K", 0)], lookup_offset=lookup_id, no_pose=no_pose)
        disps.append((1.0 / out[0].depth).float().cpu().numpy()[:, 0])
        if out[0].log_var is not None:
            variances.append(torch.exp(out[0].log_var).float().cpu().numpy()[:, 0])
    disp = np.concatenate(disps) if disps else np.zeros((0, 1, 1), np.float32)
    return disp, (np.concatenate(variances) if variances else None)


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
    disp, var = predict_split(system, ds, src.network, batch_size=ev.batch_size, device=device, lookup_id=lookup)
    result = evaluate_depth(gt, disp, cfg)
    metrics: dict[str, Any] = {**result.to_dict(), **_provenance(params, src, description, meta), "gt_path": _relative(gt_path)}
    if var is not None and ev.uncertainty:
        unc = evaluate_uncertainty(gt, disp, var, cfg, ev.sparsification)
        metrics["uncertainty"] = {k: unc[k] for k in ("ause_abs_rel", "aurg_abs_rel", "ause_rmse", "aurg_rmse", "n_images")}
    if ev.per_region and m.get("truth"):
        truth = load_truth_artifact(prepare_dir(prepared) / m["truth"])
        if tuple(str(n) for n in truth["names"]) != tuple(names):
            raise ValueError(f"{prepare_dir(prepared) / m['truth']}: its frames are not the test split's")
        # dense truth: no crop, the protocol's range, scaling and top-fraction (Cityscapes' bonnet)
        dense = depth_config_from_dict({"protocol": "dense", "min_depth": cfg.min_depth, "max_depth": cfg.max_depth,
                                        "median_scaling": cfg.median_scaling, "gt_keep_top": cfg.gt_keep_top}, "evaluation")
        metrics["regions"] = region_depth_metrics(truth["depth"], disp, truth["dynamic"], truth["sky"], truth["textureless"], dense, ev.regions)
        metrics["regions_protocol"] = "dense"
    n_fig = min(ev.figure_images, len(names))
    arrays: dict[str, np.ndarray] = {
        "disp": disp[:n_fig].astype(np.float32),
        "names": np.asarray(names[:n_fig], dtype=str),
        "image_paths": np.asarray([_relative(ds.frame_path(i, 0)) for i in range(n_fig)], dtype=str),
    }
    if var is not None:
        arrays["uncert"] = var[:n_fig].astype(np.float32)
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
        preds = write_trajectories(net, m["dataset_root"], m["test_sequences"], h, w, out / ".pred", device=device, img_ext=m.get("img_ext", "png"))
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

    with start_run(params.tracking, stage=f"evaluate@{src.artifact}", params={"evaluation": to_dict(params.evaluation), "model": model, "seed": seed},
                   tags=stage_tags) as tracker:
        if src.network == "pose":
            metrics = _evaluate_odometry(params, src, out, device)
            flat = {f"{s}/{k}": metrics[s][k] for s in metrics if isinstance(metrics.get(s), dict) and "t_err" in metrics[s]
                    for k in ("t_err", "r_err", "ate") if isinstance(metrics[s].get(k), (int, float))}
            tracker.log_artifact(out / "odometry.json")
            summary = ", ".join(f"{k} {v:.3f}" for k, v in flat.items())
        else:
            metrics = _evaluate_depth(params, src, out, device)
            flat = {k: metrics[k] for k in ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3") if isinstance(metrics.get(k), (int, float))}
            for region, values in (metrics.get("regions") or {}).items():
                if isinstance(values.get("abs_rel"), (int, float)):
                    flat[f"regions/{region}/abs_rel"] = values["abs_rel"]
            for k, v in (metrics.get("uncertainty") or {}).items():
                if isinstance(v, (int, float)):
                    flat[f"uncertainty/{k}"] = v
            tracker.log_artifact(out / "metrics.json")
            summary = f"abs_rel {flat.get('abs_rel', float('nan')):.4f}, rmse {flat.get('rmse', float('nan')):.4f}"
        tracker.log_metrics(flat)
        tracker.set_tags({"umdepth.dataset": metrics.get("dataset", ""), "umdepth.resolution": "x".join(str(v) for v in metrics.get("resolution") or [])})
    print(f"evaluate {src.artifact} ({src.network}, {metrics.get('dataset')}): {summary} -> {out}")
    return metrics
