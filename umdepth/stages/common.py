"""What the stages share: the datasets of each run, run params for hashing, and the training logs.

Datasets are built from the prepare stages' manifests (:func:`umdepth.data.manifest.read_manifest`),
never from paths re-derived from params. The flow cache, the training items and the evaluation
items of one run use the same split, size and frame ids.
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from umdepth.atomic import write_text
from umdepth.data.manifest import read_manifest
from umdepth.schema import to_dict
from umdepth.stages.runs import prepare_dir
from umdepth.stages.sections import StudentRunConfig, TeacherRunConfig

__all__ = [
    "manifest_of",
    "frame_ids_of",
    "train_dataset",
    "kitti_split_dataset",
    "cityscapes_test_dataset",
    "hashable_train",
    "TrainLog",
    "finite_or_none",
]

#: TrainConfig knobs that do not change what a run computes: left out of the params hash, so that
#: e.g. logging more often does not invalidate a checkpoint to resume from.
NON_RESULT_KEYS = (
    "progress",
    "progress_every_s",
    "log_every",
    "checkpoint_every",
    "keep_last",
    "num_workers",
    "val_every",
    "dist_timeout_s",
)


def manifest_of(dataset: str) -> dict[str, Any]:
    """The manifest of ``artifacts/prepare_<dataset>`` (``dataset_root`` resolved)."""
    return read_manifest(prepare_dir(dataset))


def frame_ids_of(run: StudentRunConfig | TeacherRunConfig, extra: Sequence[int] = ()) -> tuple[int, ...]:
    """``(0, ...)``: the target frame, then every source / lookup / flow frame the run reads."""
    if isinstance(run, TeacherRunConfig):
        ids = set(run.source_ids)
    else:
        ids = set(run.step.source_ids) | {run.step.lookup_id, run.step.flow_source}
    return (0, *sorted(ids | set(extra)))


def train_dataset(
    dataset: str,
    run: StudentRunConfig | TeacherRunConfig,
    *,
    height: int,
    width: int,
    is_train: bool,
    seed: int | None,
    frame_ids: Sequence[int] | None = None,
) -> Any:
    """The training split of ``dataset`` (``kitti_raw``, ``odometry``, ``cityscapes``) at ``height x width``.

    ``is_train`` draws the run's flip / colour augmentation from ``seed``; ``is_train=False`` gives the
    un-augmented frames (the flow cache).
    """
    m = manifest_of(dataset)
    root = m["dataset_root"]
    ids = tuple(frame_ids or frame_ids_of(run))
    common = dict(is_train=is_train, augment=run.augment, seed=seed)
    if dataset == "kitti_raw":
        from umdepth.data.kitti_raw import KittiRawDataset

        split = prepare_dir(dataset) / m["splits"]["train"]
        return KittiRawDataset(
            root, split, height, width, frame_ids=ids, img_ext=m.get("img_ext", "png"), load_truth=False, **common
        )
    if dataset == "odometry":
        from umdepth.data.kitti_odometry import KittiOdometryDataset

        return KittiOdometryDataset(
            root,
            m["train_sequences"],
            height,
            width,
            frame_ids=ids,
            img_ext=m.get("img_ext", "png"),
            edge_frames="skip",
            **common,
        )
    if dataset == "cityscapes":
        from umdepth.data.cityscapes import CityscapesDataset

        # frame_stride 2: frame id -1 is the frame number - 2 (ManyDepth's Cityscapes lookup)
        return CityscapesDataset(
            root, m["train_split"], height, width, frame_ids=ids, frame_stride=2, load_truth=False, **common
        )
    raise ValueError(f"dataset: expected kitti_raw, odometry or cityscapes, got {dataset!r}")


def kitti_split_dataset(split: str, *, height: int, width: int, frame_ids: Sequence[int], with_gt: bool = True) -> Any:
    """Un-augmented KITTI raw items of the ``val`` or ``test`` split, with the GT artifact as ``depth_gt``.

    Eigen's test list names the first frame of several drives (e.g. ``2011_09_26_drive_0002_sync
    0000000000``), whose lookup frame does not exist: the test split takes ManyDepth's blank image
    there (warned once per file); the val split, like the training split, has no drive edge and
    treats a missing neighbour as an error.
    """
    from umdepth.data.kitti_raw import KittiRawDataset

    m = manifest_of("kitti_raw")
    gt = None
    if with_gt:
        gt = prepare_dir("kitti_raw") / m["gt"][split]
    return KittiRawDataset(
        m["dataset_root"],
        prepare_dir("kitti_raw") / m["splits"][split],
        height,
        width,
        frame_ids=tuple(frame_ids),
        img_ext=m.get("img_ext", "png"),
        depth_gt=gt,
        load_truth=False,
        missing_neighbour="blank" if split == "test" else "error",
    )


def cityscapes_test_dataset(*, height: int, width: int, frame_ids: Sequence[int]) -> Any:
    """Un-augmented Cityscapes items of the test list (the GT is the prepare stage's artifact)."""
    from umdepth.data.cityscapes import CityscapesDataset

    m = manifest_of("cityscapes")
    return CityscapesDataset(
        m["dataset_root"],
        m["test_split"],
        height,
        width,
        frame_ids=tuple(frame_ids),
        frame_stride=2,
        split_lines=prepare_dir("cityscapes") / m["splits"]["test"],
        load_gt=False,
        load_truth=False,
    )


def hashable_train(train: Any) -> dict[str, Any]:
    """The TrainConfig as a plain mapping without the knobs that do not change the result."""
    return {k: v for k, v in to_dict(train).items() if k not in NON_RESULT_KEYS}


def finite_or_none(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


class TrainLog:
    """Writes the run's training log (the report's curves); CSV copies for ``dvc plots``.

    One JSON object per logged step (``step``, ``loss/<term>``, ``loss/total``, ``lr``) and one per
    validation (``step``, ``val/<metric>``; step 0 is the untrained network). During the run the
    lines go to ``checkpoints/train_log.jsonl`` (resume state, next to the checkpoints); only a run
    that finished publishes ``train_log.jsonl`` and the CSVs in the run folder, so a failing run
    leaves the previous run's log in place. On resume the lines past the resume step are dropped
    first (the resumed run logs them again, with the same values).

    Args:
        directory: the run folder.
        log_every: steps between loss lines (the loop's ``log_every``).
        resume_step: the step the run resumes from (None: a fresh run, the log starts empty).
    """

    FILE = "train_log.jsonl"
    LOSS_CSV = "train_log.csv"
    VAL_CSV = "val_log.csv"

    def __init__(self, directory: Path, *, log_every: int, resume_step: int | None) -> None:
        self.path = Path(directory) / self.FILE
        self.live = Path(directory) / "checkpoints" / self.FILE
        self.log_every = int(log_every)
        kept: list[str] = []
        if resume_step is not None and self.live.is_file():
            for line in self.live.read_text(encoding="utf-8").splitlines():
                try:
                    rec = json.loads(line)
                except json.JSONDecodeError:
                    continue  # a line cut by a kill
                if isinstance(rec, dict) and isinstance(rec.get("step"), int) and rec["step"] <= resume_step:
                    kept.append(json.dumps(rec, sort_keys=True))
        self.live.parent.mkdir(parents=True, exist_ok=True)
        write_text(self.live, "".join(line + "\n" for line in kept))
        self._fh = open(self.live, "a", encoding="utf-8")  # appended line by line: a kill loses at most one line

    def write(self, record: Mapping[str, Any]) -> None:
        self._fh.write(json.dumps({k: finite_or_none(v) for k, v in record.items()}, sort_keys=True) + "\n")
        self._fh.flush()

    def validation(self, step: int, metrics: Mapping[str, float]) -> None:
        self.write({"step": int(step), **{f"val/{k}": float(v) for k, v in metrics.items()}})

    def __call__(self, end: Any) -> None:
        """The loop's ``StepEnd`` callback."""
        if end.step % self.log_every and end.step != end.total_steps:
            return
        lrs = [g["lr"] for g in end.optimizer.param_groups if g.get("lr", 0.0) > 0.0]
        rec: dict[str, Any] = {"step": int(end.step), "epoch": int(end.epoch), "loss/total": float(end.loss)}
        rec.update({f"loss/{k}": float(v) for k, v in end.terms.items()})
        rec["lr"] = float(lrs[0]) if lrs else 0.0
        self.write(rec)

    def close(self, *, publish: bool = True) -> None:
        """Stop writing; with ``publish`` (the run finished) write ``train_log.jsonl`` and the CSVs."""
        if not self._fh.closed:
            self._fh.close()
        if publish:
            write_text(self.path, self.live.read_text(encoding="utf-8"))
            self.write_csvs()

    def records(self) -> list[dict[str, Any]]:
        out = []
        for line in self.live.read_text(encoding="utf-8").splitlines():
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                continue
            if isinstance(rec, dict) and isinstance(rec.get("step"), int):
                out.append(rec)
        return out

    def write_csvs(self) -> None:
        """``train_log.csv`` (loss lines) and ``val_log.csv`` (validations): DVC plots read CSV, not JSONL."""
        recs = self.records()
        for name, prefix in ((self.LOSS_CSV, "loss/"), (self.VAL_CSV, "val/")):
            rows = [r for r in recs if any(k.startswith(prefix) for k in r)]
            cols = ["step"] + sorted(
                {k for r in rows for k in r if k.startswith(prefix) or (prefix == "loss/" and k == "lr")}
            )
            buf = io.StringIO()
            w = csv.writer(buf, lineterminator="\n")
            w.writerow(cols)
            for r in sorted(rows, key=lambda r: r["step"]):
                w.writerow(["" if r.get(c) is None else (repr(float(r[c])) if c != "step" else r[c]) for c in cols])
            write_text(self.path.parent / name, buf.getvalue())


def to_float_dict(metrics: Mapping[str, Any]) -> dict[str, float]:
    return {k: float(v) for k, v in metrics.items() if isinstance(v, (int, float, np.floating))}
