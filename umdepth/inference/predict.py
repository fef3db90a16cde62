"""Depth for users: a trained checkpoint on an image folder or a video file (``umdepth predict``).

- **Networks.** ``teacher``: the single-frame depth network (any image). ``student``: the multi-frame
  UM-Depth network, which needs the *previous* frame: frames are taken in order (a folder sorted by
  file name, or a video's frame order), and the first frame, which has no previous one, runs with the
  zero cost volume the student is trained with for that case (ManyDepth's "no pose" augmentation).
  ``auto`` takes what the checkpoint was trained as. A student checkpoint can also be run as ``teacher``.
- **Resolution.** Each frame is resized to the training resolution stored in the checkpoint (or
  ``height``/``width``); the predicted disparity ``1 / D`` is resized back to the frame's size
  (bilinear, as the evaluation protocol resizes disparities) and inverted.
- **Units.** Self-supervised monocular depth is known only up to scale: the network's own units (its
  training range 0.1-100; a trained KITTI model says 0.1-0.5 where the truth says 5-80 m) are no
  metres. By default the outputs are *relative* depth and their names say so. A metric scale, the
  metres per network unit, is either given (``depth_scale``, e.g. a ratio measured against LiDAR) or
  read from the ``metrics.json`` of the model's depth evaluation (``scale_from``: the factor the
  evaluation multiplied by, ``pred_depth_scale_factor * ratio_median``, the median over the test
  split of the per-image median-scaling ratios); only then are the outputs metres.
- **Outputs** per frame ``<name>``, relative (no metric scale): ``<name>_depth_relative.npz`` with
  ``depth`` and ``disparity`` (H, W) float32 in network units, ``units = "relative"`` (and
  ``log_variance`` for a student with an uncertainty head). With a metric scale: ``<name>_depth.npz``
  (the same arrays in metres, ``units = "metres"``) and, format ``png16``, ``<name>_depth.png``, the
  KITTI depth-map convention: 16-bit ``round(metres * 256)``, 0 = no depth, clipped to [1, 65535]
  (up to 256 m). A ``png16`` without a metric scale is refused: a KITTI tool would read network
  units as metres. Either way ``<name>_preview.png``, the disparity in matplotlib's ``magma`` colormap
  (per-frame range [min, 95th percentile], as monodepth2's previews). Video frames are named
  ``frame_000000``, ...; every file is written atomically.
- **Precision.** ``precision="bf16"`` runs the networks under ``torch.autocast`` in bfloat16 (weights
  stay fp32; the depth is converted to fp32 before it is inverted and resized); ``channels_last`` puts
  the network and its inputs in channels-last memory format. Both change the numbers slightly (bf16
  has an 8-bit mantissa: relative differences of the order of 1e-2), never the outputs' format;
  the default ``fp32`` is exact. ``benchmarks/bench_predict.py`` measures what they gain.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
import torch
from torch import nn

from umdepth.atomic import save_npz
from umdepth.data.images import ImageError, read_rgb, resize_image, write_image
from umdepth.training.checkpoint import CheckpointError, load_weights
from umdepth.training.student_system import StudentSystem, description_of, student_forward, system_from_description

__all__ = [
    "PredictError",
    "IMAGE_SUFFIXES",
    "PRECISIONS",
    "OUTPUT_FORMATS",
    "DepthResult",
    "DepthPredictor",
    "list_images",
    "iter_folder",
    "iter_video",
    "depth_to_png16",
    "png16_to_depth",
    "colourise_disparity",
    "scale_from_metrics",
    "predict_frames",
    "PredictSummary",
    "run_predict",
]

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp")
OUTPUT_FORMATS = ("png16", "npz")
NetworkChoice = Literal["auto", "teacher", "student"]
Precision = Literal["fp32", "bf16"]
PRECISIONS = ("fp32", "bf16")


class PredictError(ValueError):
    """A user input of ``umdepth predict`` is unusable (empty folder, unreadable video, wrong size)."""


@dataclass(frozen=True)
class DepthResult:
    """One frame's prediction at the frame's own size (H, W), float32."""

    depth: np.ndarray
    disparity: np.ndarray
    log_variance: np.ndarray | None = None


def _resize(m: np.ndarray, height: int, width: int) -> np.ndarray:
    if m.shape == (height, width):
        return m
    return cv2.resize(np.ascontiguousarray(m, dtype=np.float32), (width, height), interpolation=cv2.INTER_LINEAR)


class DepthPredictor:
    """A trained network ready to predict depth frame by frame.

    Args:
        system: a TeacherSystem or :class:`StudentSystem` with trained weights.
        description: its model description (:func:`umdepth.training.student_system.model_description`).
        network: ``"teacher"`` or ``"student"`` (``"auto"``: the description's).
        device: torch device.
        height, width: network input size (default: the training size of the description).
        precision: ``"fp32"`` (exact) or ``"bf16"`` (bfloat16 autocast of the networks; weights stay fp32).
        channels_last: channels-last memory format for the networks and their 4-D inputs.

    Raises:
        PredictError: ``student`` asked of a teacher-only checkpoint, a size not divisible by 32, or
            an unknown precision.
    """

    def __init__(
        self,
        system: nn.Module,
        description: dict[str, Any],
        network: NetworkChoice = "auto",
        *,
        device: str | torch.device = "cpu",
        height: int | None = None,
        width: int | None = None,
        precision: Precision = "fp32",
        channels_last: bool = False,
    ) -> None:
        if precision not in PRECISIONS:
            raise PredictError(f"precision: expected one of {', '.join(PRECISIONS)}, got {precision!r}")
        self.precision: Precision = precision
        self.channels_last = bool(channels_last)
        trained = description["network"]
        self.network = trained if network == "auto" else network
        if self.network not in ("teacher", "student"):
            raise PredictError(f"network: expected auto, teacher or student, got {network!r}")
        if self.network == "student" and not isinstance(system, StudentSystem):
            raise PredictError(
                "network: 'student' needs a student checkpoint; this one holds a single-frame teacher "
                "(use --network teacher)"
            )
        self.height = int(height or description["height"])
        self.width = int(width or description["width"])
        if self.height % 32 or self.width % 32:
            raise PredictError(
                f"height/width: the networks need multiples of 32 (five stride-2 levels), "
                f"got {self.height}x{self.width}"
            )
        self.device = torch.device(device)
        self.system = system.to(self.device).eval()
        if self.channels_last:
            self.system.to(memory_format=torch.channels_last)
        self.lookup_offset = int(description.get("lookup_offset", -1))
        #: the training run's params hash (from the weights' provenance; None when the file has none)
        self.params_hash: str | None = None
        K = np.eye(4, dtype=np.float32)
        K[:3, :3] = np.asarray(description["intrinsics"], dtype=np.float32)
        K[0] *= self.width
        K[1] *= self.height
        self.K = torch.from_numpy(K)[None].to(self.device)

    @classmethod
    def from_checkpoint(
        cls,
        path: str | os.PathLike[str],
        network: NetworkChoice = "auto",
        *,
        device: str | torch.device = "cpu",
        height: int | None = None,
        width: int | None = None,
        precision: Precision = "fp32",
        channels_last: bool = False,
    ) -> DepthPredictor:
        """Load a ``model.pt`` (or a training checkpoint) whose config carries a model description.

        ``precision`` and ``channels_last`` as in :class:`DepthPredictor`.

        Raises:
            FileNotFoundError: no such file.
            CheckpointError: unreadable, no model description, or weights that do not fit it.
        """
        p = Path(path)
        if not p.is_file():
            raise FileNotFoundError(f"checkpoint {str(p)!r} does not exist (a training stage writes <out>/model.pt)")
        data = load_weights(p)
        description = description_of(data, str(p))
        system = system_from_description(description)
        try:
            system.load_state_dict(data["model"], strict=True)
        except RuntimeError as exc:
            raise CheckpointError(f"{p}: the weights do not fit the model description they carry: {exc}") from None
        predictor = cls(
            system,
            description,
            network,
            device=device,
            height=height,
            width=width,
            precision=precision,
            channels_last=channels_last,
        )
        predictor.params_hash = data.get("params_hash")
        return predictor

    @property
    def uses_previous(self) -> bool:
        """Whether predictions read the previous frame (the student)."""
        return self.network == "student"

    def _tensor(self, image: np.ndarray, what: str) -> torch.Tensor:
        if not isinstance(image, np.ndarray) or image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            got = f"{image.dtype} {image.shape}" if isinstance(image, np.ndarray) else type(image).__name__
            raise PredictError(f"{what}: expected an (H, W, 3) uint8 RGB image, got {got}")
        small = np.ascontiguousarray(resize_image(image, self.height, self.width))
        x = torch.from_numpy(small).permute(2, 0, 1).float().div_(255.0)[None].to(self.device)
        return x.contiguous(memory_format=torch.channels_last) if self.channels_last else x

    @torch.no_grad()
    def __call__(self, image: np.ndarray, previous: np.ndarray | None = None) -> DepthResult:
        """Depth of ``image`` (H, W, 3) uint8 RGB; ``previous`` is the frame before it (student only)."""
        target = self._tensor(image, "image")
        H, W = image.shape[:2]
        with torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.precision == "bf16"):
            depth, log_var_t = self._forward(target, previous)
        # fp32 before inverting: 1 / depth in bf16 would lose digits the fp32 path keeps
        disp = _resize((1.0 / depth.float())[0, 0].cpu().numpy(), H, W)
        log_var = None if log_var_t is None else log_var_t[0, 0].float().cpu().numpy()
        return DepthResult(
            depth=(1.0 / disp).astype(np.float32),
            disparity=disp.astype(np.float32),
            log_variance=None if log_var is None else _resize(log_var, H, W).astype(np.float32),
        )

    def _forward(self, target: torch.Tensor, previous: np.ndarray | None) -> tuple[torch.Tensor, torch.Tensor | None]:
        """(1, 1, h, w) depth (and log-variance, student with an uncertainty head) at the network size."""
        log_var = None
        if self.network == "student":
            assert isinstance(self.system, StudentSystem)
            first = previous is None
            lookup = target if first else self._tensor(previous, "previous")
            no_pose = torch.tensor([first], device=self.device)
            # scale 0 only: the heads of scales 1-3 (a third of scale 0's work) feed only the training losses
            out = student_forward(
                self.system, target, lookup, self.K, lookup_offset=self.lookup_offset, no_pose=no_pose, scales=(0,)
            )
            depth, log_var = out[0].depth, out[0].log_var
        else:
            net = self.system.teacher if isinstance(self.system, StudentSystem) else self.system.depth  # type: ignore[union-attr]
            depth = net(target, scales=(0,))[0].depth
        return depth, log_var


# ------------------------------------------------------------------------------ frame sources ----
def list_images(folder: str | os.PathLike[str]) -> list[Path]:
    """Image files of ``folder`` (``IMAGE_SUFFIXES``, not recursive), sorted by name.

    Raises:
        FileNotFoundError: no such folder.
        PredictError: it holds no image.
    """
    d = Path(folder)
    if not d.is_dir():
        raise FileNotFoundError(f"input folder {str(d)!r} does not exist")
    files = sorted(p for p in d.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise PredictError(f"{d}: no images ({', '.join(IMAGE_SUFFIXES)}) in this folder")
    return files


def iter_folder(folder: str | os.PathLike[str]) -> Iterator[tuple[str, np.ndarray]]:
    """``(stem, RGB image)`` of each image of ``folder`` in name order."""
    for path in list_images(folder):
        try:
            yield path.stem, read_rgb(path)
        except ImageError as exc:
            raise PredictError(str(exc)) from None


def _open_video(path: str | os.PathLike[str]) -> cv2.VideoCapture:
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"input video {str(p)!r} does not exist")
    cap = cv2.VideoCapture(str(p))
    if not cap.isOpened():
        cap.release()
        raise PredictError(f"{p}: cannot open the video (unknown container/codec, or not a video file)")
    return cap


def iter_video(path: str | os.PathLike[str]) -> Iterator[tuple[str, np.ndarray]]:
    """``("frame_000000", RGB frame)``, ... of a video read with ``cv2.VideoCapture``.

    Raises:
        FileNotFoundError: no such file.
        PredictError: the file cannot be opened as a video, or yields no frame.
    """
    cap = _open_video(path)
    try:
        i = 0
        while True:
            ok, frame = cap.read()
            if not ok:
                break
            yield f"frame_{i:06d}", cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)
            i += 1
        if i == 0:
            raise PredictError(f"{path}: the video yields no frame (empty or unreadable stream)")
    finally:
        cap.release()


def _video_length(path: str | os.PathLike[str]) -> int | None:
    cap = _open_video(path)
    try:
        n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    finally:
        cap.release()
    return n if n > 0 else None


# ---------------------------------------------------------------------------------- outputs ----
def depth_to_png16(depth: np.ndarray) -> np.ndarray:
    """(H, W) depth -> uint16 ``round(depth * 256)`` clipped to [1, 65535] (KITTI convention, 0 = none)."""
    d = np.asarray(depth, dtype=np.float64)
    out = np.clip(np.round(np.where(np.isfinite(d), d, 0.0) * 256.0), 1, 65535).astype(np.uint16)
    out[~np.isfinite(d) | (d <= 0)] = 0
    return out


def png16_to_depth(png: np.ndarray) -> np.ndarray:
    """Inverse of :func:`depth_to_png16`: float32 value / 256 (0 stays 0 = no depth)."""
    return np.asarray(png, dtype=np.float32) / 256.0


def colourise_disparity(disp: np.ndarray, colormap: str = "magma") -> np.ndarray:
    """(H, W) disparity -> (H, W, 3) uint8 RGB preview, range [min, 95th percentile] (monodepth2)."""
    import matplotlib

    d = np.asarray(disp, dtype=np.float64)
    lo, hi = float(np.min(d)), float(np.percentile(d, 95))
    scaled = np.clip((d - lo) / (hi - lo), 0.0, 1.0) if hi > lo else np.zeros_like(d)
    rgba = matplotlib.colormaps[colormap](scaled)
    return (rgba[..., :3] * 255.0 + 0.5).astype(np.uint8)


def scale_from_metrics(
    path: str | os.PathLike[str], *, network: str | None = None, params_hash: str | None = None
) -> float:
    """Metres per network unit measured by a depth evaluation: ``pred_depth_scale_factor * ratio_median``.

    ``path`` is the ``metrics.json`` of ``evaluate@<model>`` (``artifacts/evaluate/<model>/metrics.json``,
    or ``umdepth evaluate depth --out``): the evaluation multiplied each prediction by
    ``pred_depth_scale_factor`` and then, with median scaling, by the image's ratio
    ``median(gt) / median(pred)``; ``ratio_median`` is the median of those ratios over the split.
    Without median scaling the factor alone is the scale.

    Args:
        network: the network the predictions come from; refused if the file measured another one.
        params_hash: the training run of the checkpoint; refused if the file measured another run.

    Raises:
        PredictError: no such file, not JSON, no positive ratio, or another network or run.
    """
    p = Path(path)
    if not p.is_file():
        raise PredictError(
            f"{p}: no such file "
            "(expected the metrics.json of a depth evaluation, artifacts/evaluate/<model>/metrics.json)"
        )
    try:
        m = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise PredictError(f"{p}: not a JSON file ({exc})") from None
    if not isinstance(m, dict) or "ratio_median" not in m:
        raise PredictError(
            f"{p}: no 'ratio_median' "
            "(expected the metrics.json of a depth evaluation, artifacts/evaluate/<model>/metrics.json)"
        )
    ratio, factor, median_scaling = (
        m["ratio_median"],
        m.get("pred_depth_scale_factor", 1.0),
        m.get("median_scaling", True),
    )
    if not _positive(factor):
        raise PredictError(f"{p}: 'pred_depth_scale_factor' is not a positive number (got {factor!r})")
    if median_scaling and not _positive(ratio):
        raise PredictError(
            f"{p}: 'ratio_median' is not a positive number (got {ratio!r}): the evaluation measured no scale"
        )
    if network is not None and m.get("network") not in (None, network):
        raise PredictError(
            f"{p}: measured the {m['network']} network; this prediction runs the {network} (its scale differs)"
        )
    if params_hash is not None and m.get("params_hash") not in (None, params_hash):
        raise PredictError(
            f"{p}: measured the training run with params hash {m['params_hash']}; "
            f"the checkpoint holds run {params_hash}"
        )
    return float(factor * ratio) if median_scaling else float(factor)


def _positive(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0


def _write_outputs(
    out: Path, name: str, result: DepthResult, formats: Sequence[str], preview: bool, metric_scale: float | None
) -> list[Path]:
    metric = metric_scale is not None
    depth = result.depth * np.float32(metric_scale) if metric else result.depth
    written = []
    if "png16" in formats:
        assert metric, "png16 needs metres (checked by predict_frames)"
        written.append(out / f"{name}_depth.png")
        write_image(written[-1], depth_to_png16(depth))
    if "npz" in formats:
        written.append(out / f"{name}_depth.npz" if metric else out / f"{name}_depth_relative.npz")
        arrays = {
            "depth": depth.astype(np.float32),
            "disparity": (1.0 / depth).astype(np.float32),
            "units": np.asarray("metres" if metric else "relative"),
        }
        if result.log_variance is not None:
            arrays["log_variance"] = result.log_variance
        save_npz(written[-1], **arrays)
    if preview:
        written.append(out / f"{name}_preview.png")
        write_image(written[-1], colourise_disparity(result.disparity))
    return written


def predict_frames(
    predictor: DepthPredictor,
    frames: Iterable[tuple[str, np.ndarray]],
    out_dir: str | os.PathLike[str],
    *,
    formats: Sequence[str] | None = None,
    preview: bool = True,
    depth_scale: float | None = None,
    total: int | None = None,
    progress: bool = True,
) -> tuple[int, list[Path]]:
    """Predict every frame (in order; the student reads the previous one) and write its outputs.

    ``depth_scale``: metres per network unit; None writes relative depth. ``formats`` (default: every
    format the scale allows, :func:`_formats`) as in the module docstring.

    Returns:
        ``(frames predicted, files written)``.
    """
    from tqdm import tqdm

    formats = _formats(formats, preview, depth_scale)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    previous: np.ndarray | None = None
    count, written = 0, []
    for name, image in tqdm(frames, total=total, desc="predict", unit="frame", disable=not progress):
        if previous is not None and previous.shape != image.shape:
            raise PredictError(
                f"{name}: frame size {image.shape[:2]} differs from the previous frame's {previous.shape[:2]} "
                "(a sequence has one size)"
            )
        result = predictor(image, previous if predictor.uses_previous else None)
        written += _write_outputs(out, name, result, formats, preview, depth_scale)
        previous, count = image, count + 1
    return count, written


def _formats(formats: Sequence[str] | None, preview: bool, depth_scale: float | None) -> tuple[str, ...]:
    """The depth outputs to write; raises PredictError for unknown ones or a KITTI PNG without metres."""
    if depth_scale is not None and not (
        isinstance(depth_scale, (int, float)) and depth_scale > 0 and math.isfinite(depth_scale)
    ):
        raise PredictError(f"depth_scale: expected > 0 (metres per network unit), got {depth_scale}")
    if formats is None:
        return OUTPUT_FORMATS if depth_scale is not None else ("npz",)
    bad = [f for f in formats if f not in OUTPUT_FORMATS]
    if bad or not (formats or preview):
        raise PredictError(f"formats: expected a subset of {OUTPUT_FORMATS} (or a preview), got {list(formats)}")
    if "png16" in formats and depth_scale is None:
        raise PredictError(
            "format png16 is the KITTI depth map (metres * 256) and needs metres: give the metric scale with "
            "--scale FACTOR or --scale-from artifacts/evaluate/<model>/metrics.json "
            "(without one, npz holds relative depth)"
        )
    return tuple(formats)


@dataclass(frozen=True)
class PredictSummary:
    """What :func:`run_predict` did; ``metric_scale`` is the metres per network unit applied (None: relative depth)."""

    frames: int
    network: str
    files: tuple[Path, ...]
    out_dir: Path
    metric_scale: float | None = None


def run_predict(
    source: str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    checkpoint: str | os.PathLike[str],
    *,
    network: NetworkChoice = "auto",
    formats: Sequence[str] | None = None,
    preview: bool = True,
    device: str = "cpu",
    height: int | None = None,
    width: int | None = None,
    depth_scale: float | None = None,
    scale_from: str | os.PathLike[str] | None = None,
    progress: bool = True,
    precision: Precision = "fp32",
    channels_last: bool = False,
) -> PredictSummary:
    """``umdepth predict``: depth of an image folder or a video file with a trained checkpoint.

    Relative depth unless a metric scale is given: ``depth_scale`` (metres per network unit) or
    ``scale_from``, a depth evaluation's ``metrics.json`` (:func:`scale_from_metrics`; it must have
    measured this checkpoint's network and training run). ``precision`` (``fp32`` / ``bf16``) and
    ``channels_last`` as in :class:`DepthPredictor`.

    Raises:
        FileNotFoundError: missing checkpoint, folder or video.
        CheckpointError: unreadable checkpoint / no model description.
        PredictError: empty folder, unreadable video, bad options, both scales, an unusable metrics file.
    """
    if precision not in PRECISIONS:  # before any file is read
        raise PredictError(f"precision: expected one of {', '.join(PRECISIONS)}, got {precision!r}")
    if depth_scale is not None and scale_from is not None:
        raise PredictError("depth_scale and scale_from: give one metric scale, not both")
    if scale_from is not None:
        scale_from_metrics(scale_from)  # the file's own errors before the model loads
    _formats(formats, preview, 1.0 if scale_from is not None else depth_scale)
    src = Path(source)
    if not src.exists():
        raise FileNotFoundError(f"input {str(src)!r} does not exist (expected an image folder or a video file)")
    if src.is_dir():
        frames, total = iter_folder(src), len(list_images(src))  # lists (and checks) before loading the model
    else:
        frames, total = iter_video(src), _video_length(src)
    predictor = DepthPredictor.from_checkpoint(
        checkpoint, network, device=device, height=height, width=width, precision=precision, channels_last=channels_last
    )
    if scale_from is not None:
        depth_scale = scale_from_metrics(scale_from, network=predictor.network, params_hash=predictor.params_hash)
    n, files = predict_frames(
        predictor,
        frames,
        out_dir,
        formats=formats,
        preview=preview,
        depth_scale=depth_scale,
        total=total,
        progress=progress,
    )
    return PredictSummary(n, predictor.network, tuple(files), Path(out_dir), depth_scale)
