"""``umdepth predict`` end to end on a few synthetic frames with freshly initialised tiny checkpoints:
teacher and student (previous frame), image folder and video, file formats (relative depth by default,
the KITTI 16-bit PNG = metres * 256 only with a metric scale, npz, magma preview), and the user errors."""

from __future__ import annotations

import argparse
import json

import cv2
import numpy as np
import pytest
import torch

from umdepth.cli import main as cli_main
from umdepth.data.images import read_png_uint16, read_rgb, resize_image, write_image
from umdepth.inference.cli import register
from umdepth.inference.predict import (
    DepthPredictor,
    PredictError,
    colourise_disparity,
    depth_to_png16,
    png16_to_depth,
    run_predict,
)
from umdepth.models.build import CostVolumeConfig, PoseConfig, StudentConfig, TeacherConfig, build_pose, build_teacher
from umdepth.models.encoders import EncoderConfig
from umdepth.models.pbu_hrnet import PBUHRNetConfig
from umdepth.training import seed_everything
from umdepth.training.checkpoint import CheckpointError, save_weights
from umdepth.training.student_system import build_student_system, model_description, student_forward
from umdepth.training.teacher_step import TeacherSystem

TEACHER = TeacherConfig(encoder=EncoderConfig(name="resnet18", width=0.0625), decoder_channels=(4, 4, 8, 8, 16))
POSE = PoseConfig(encoder=EncoderConfig(name="resnet18", width=0.0625, num_input_images=2), hidden_channels=8)
STUDENT = StudentConfig(
    encoder=EncoderConfig(name="groupmamba", stem_channels=8, dims=(16, 16, 16, 16), depths=(1, 1, 1, 1)),
    pbu=PBUHRNetConfig(
        channels=(4, 4, 8, 8, 8, 8),
        n_bins=8,
        bin_width_hidden=8,
        bin_logit_hidden=8,
        prompt_size=(2, 4),
        refine_hidden=4,
    ),
    cost_volume=CostVolumeConfig(num_depth_bins=8),
)
FRAME_H, FRAME_W = 48, 80  # any size: frames are resized to the network's 64 x 64 and back


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory):
    base = tmp_path_factory.mktemp("ckpt")
    seed_everything(0)
    teacher = TeacherSystem(build_teacher(TEACHER), build_pose(POSE))
    teacher_meta = {
        "stage": "train_teacher",
        "config": {"model": model_description("teacher", teacher=TEACHER, pose=POSE, height=64, width=64)},
    }
    save_weights(base / "teacher.pt", teacher.state_dict(), teacher_meta)
    student = build_student_system(TEACHER, POSE, STUDENT)
    student_model = model_description("student", teacher=TEACHER, pose=POSE, student=STUDENT, height=64, width=64)
    save_weights(
        base / "student.pt", student.state_dict(), {"stage": "train_student", "config": {"model": student_model}}
    )
    provenance = {"stage": "train_teacher", "params_hash": "def456"}
    save_weights(base / "teacher_run.pt", teacher.state_dict(), teacher_meta, provenance=provenance)
    save_weights(base / "bare.pt", teacher.state_dict(), {"stage": "train_teacher", "config": {}})
    return base


@pytest.fixture(scope="module")
def frames(tmp_path_factory):
    folder = tmp_path_factory.mktemp("frames")
    rng = np.random.default_rng(0)
    tex = cv2.GaussianBlur((rng.random((FRAME_H, FRAME_W + 8, 3)) * 255).astype(np.uint8), (5, 5), 2.0)
    images = [np.ascontiguousarray(tex[:, 2 * i : 2 * i + FRAME_W]) for i in range(3)]  # a camera panning right
    for i, img in enumerate(images):
        write_image(folder / f"img_{i:02d}.png", img)
    return folder, images


def test_teacher_on_a_folder_writes_relative_depth_and_a_preview_by_default(checkpoints, frames, tmp_path):
    folder, images = frames
    summary = run_predict(folder, tmp_path, checkpoints / "teacher.pt", progress=False)
    assert summary.frames == 3 and summary.network == "teacher" and summary.metric_scale is None
    # network units are no metres: nothing named or encoded like a KITTI depth map
    assert sorted(p.name for p in summary.files) == sorted(
        f"img_{i:02d}_{k}" for i in range(3) for k in ("depth_relative.npz", "preview.png")
    )
    assert not list(tmp_path.glob("*_depth.png"))
    with np.load(tmp_path / "img_01_depth_relative.npz") as z:
        depth, disp, units = z["depth"], z["disparity"], str(z["units"])
    assert units == "relative" and depth.shape == (FRAME_H, FRAME_W)  # the frame's own size
    assert np.all(depth > 0) and np.allclose(depth * disp, 1.0, rtol=1e-5)
    assert np.array_equal(
        depth, DepthPredictor.from_checkpoint(checkpoints / "teacher.pt")(images[1]).depth
    )  # unscaled
    preview = read_rgb(tmp_path / "img_01_preview.png")
    assert preview.shape == (FRAME_H, FRAME_W, 3) and len(np.unique(preview.reshape(-1, 3), axis=0)) > 1


def test_a_metric_scale_writes_the_kitti_png_in_metres(checkpoints, frames, tmp_path):
    folder, images = frames
    summary = run_predict(folder, tmp_path, checkpoints / "teacher.pt", depth_scale=40.0, progress=False)
    assert summary.metric_scale == 40.0 and len(summary.files) == 9
    raw = DepthPredictor.from_checkpoint(checkpoints / "teacher.pt")(images[1]).depth
    png = read_png_uint16(tmp_path / "img_01_depth.png")
    with np.load(tmp_path / "img_01_depth.npz") as z:
        depth, units = z["depth"], str(z["units"])
    assert units == "metres" and np.allclose(depth, raw * 40.0, rtol=1e-6)
    assert (
        png.shape == (FRAME_H, FRAME_W) and np.abs(png16_to_depth(png) - depth).max() <= 0.5 / 256 + 1e-4
    )  # metres * 256, rounded
    # metres * 256 keeps the map's detail; network units * 256 collapse it into a few grey levels
    assert len(np.unique(png)) > 10 * len(np.unique(depth_to_png16(raw)))


def test_the_kitti_png_without_a_metric_scale_is_refused(checkpoints, frames, tmp_path):
    folder, _ = frames
    with pytest.raises(PredictError, match=r"png16.*metres.*--scale FACTOR or --scale-from"):
        run_predict(folder, tmp_path / "o", checkpoints / "teacher.pt", formats=("png16",), progress=False)
    assert not (tmp_path / "o").exists()
    with pytest.raises(PredictError, match="depth_scale: expected > 0"):
        run_predict(folder, tmp_path / "o", checkpoints / "teacher.pt", depth_scale=0.0, progress=False)


def _metrics(path, **over):
    m = {
        "protocol": "eigen",
        "abs_rel": 0.1,
        "ratio_median": 25.0,
        "ratio_std": 0.05,
        "median_scaling": True,
        "pred_depth_scale_factor": 1.0,
        "n_images": 697,
        "network": "teacher",
        "params_hash": None,
        **over,
    }
    path.write_text(json.dumps(m))
    return path


def test_scale_from_an_evaluation_metrics_file(checkpoints, frames, tmp_path, capsys):
    folder, images = frames
    metrics = _metrics(tmp_path / "metrics.json", pred_depth_scale_factor=2.0)
    summary = run_predict(
        folder,
        tmp_path / "o",
        checkpoints / "teacher.pt",
        scale_from=metrics,
        formats=("png16",),
        preview=False,
        progress=False,
    )
    assert summary.metric_scale == pytest.approx(
        50.0
    )  # what the evaluation multiplied by: factor, then the median ratio
    raw = DepthPredictor.from_checkpoint(checkpoints / "teacher.pt")(images[0]).depth
    assert (
        np.abs(png16_to_depth(read_png_uint16(tmp_path / "o" / "img_00_depth.png")) - raw * 50.0).max()
        <= 0.5 / 256 + 1e-4
    )
    # the CLI flag, and a line saying where the scale came from
    args = [
        "predict",
        str(folder),
        "--checkpoint",
        str(checkpoints / "teacher.pt"),
        "--out",
        str(tmp_path / "c"),
        "--quiet",
        "--no-preview",
    ]
    assert cli_main([*args, "--scale-from", str(metrics)]) == 0
    out = capsys.readouterr().out
    assert "metres" in out and "50" in out and str(metrics) in out
    assert sorted(p.name for p in (tmp_path / "c").iterdir())[:2] == ["img_00_depth.npz", "img_00_depth.png"]
    with pytest.raises(SystemExit):  # one scale or the other
        cli_main([*args, "--scale-from", str(metrics), "--scale", "3"])
    assert "not allowed with argument" in capsys.readouterr().err


def test_scale_from_refuses_a_file_that_does_not_hold_this_model_s_scale(checkpoints, frames, tmp_path):
    folder, _ = frames
    ckpt = checkpoints / "teacher.pt"

    def refused(metrics, match, network="auto"):
        with pytest.raises(PredictError, match=match):
            run_predict(folder, tmp_path / "o", ckpt, scale_from=metrics, network=network, progress=False)

    refused(tmp_path / "missing.json", "missing.json: no such file")
    (tmp_path / "odometry.json").write_text(json.dumps({"09": {"ate": 1.0}}))
    refused(tmp_path / "odometry.json", r"odometry.json: no 'ratio_median'.*metrics.json of a depth evaluation")
    refused(_metrics(tmp_path / "nan.json", ratio_median=None), r"nan.json: 'ratio_median' is not a positive number")
    refused(
        _metrics(tmp_path / "student.json", network="student"),
        r"student.json: measured the student network.*runs the teacher",
    )
    ckpt = checkpoints / "teacher_run.pt"
    refused(
        _metrics(tmp_path / "run.json", params_hash="abc123"),
        r"run.json: measured the training run with params hash abc123.*def456",
    )
    assert (
        run_predict(
            folder,
            tmp_path / "ok",
            ckpt,
            scale_from=_metrics(tmp_path / "same.json", params_hash="def456"),
            progress=False,
        ).metric_scale
        == 25.0
    )
    (tmp_path / "bad.json").write_text("{not json")
    refused(tmp_path / "bad.json", "bad.json: not a JSON file")
    assert not (tmp_path / "o").exists()  # refused before anything was written
    with pytest.raises(PredictError, match="give one metric scale, not both"):
        run_predict(folder, tmp_path / "o", ckpt, scale_from=tmp_path / "same.json", depth_scale=2.0, progress=False)


def test_student_reads_the_previous_frame(checkpoints, frames, tmp_path):
    folder, images = frames
    summary = run_predict(folder, tmp_path, checkpoints / "student.pt", formats=("npz",), preview=False, progress=False)
    assert summary.network == "student" and sorted(p.name for p in summary.files) == [
        f"img_{i:02d}_depth_relative.npz" for i in range(3)
    ]
    predictor = DepthPredictor.from_checkpoint(checkpoints / "student.pt")
    with np.load(tmp_path / "img_02_depth_relative.npz") as z:
        assert np.allclose(z["depth"], predictor(images[2], images[1]).depth) and "log_variance" in z.files
    # the same frame with another previous frame gives another depth: the cost volume is used
    assert not np.allclose(predictor(images[2], images[1]).depth, predictor(images[2], images[2]).depth)
    # by hand: resize, pose, student; depth back at the frame size
    x = lambda im: torch.from_numpy(resize_image(im, 64, 64)).permute(2, 0, 1).float()[None] / 255  # noqa: E731
    with torch.no_grad():
        out = student_forward(predictor.system, x(images[2]), x(images[1]), predictor.K)
    manual = 1.0 / cv2.resize((1.0 / out[0].depth)[0, 0].numpy(), (FRAME_W, FRAME_H), interpolation=cv2.INTER_LINEAR)
    assert np.allclose(predictor(images[2], images[1]).depth, manual, rtol=1e-5)
    # the first frame: no previous frame -> zero cost volume
    with torch.no_grad():
        first = student_forward(predictor.system, x(images[0]), x(images[0]), predictor.K, no_pose=torch.tensor([True]))
    assert np.allclose(
        1.0 / predictor(images[0]).disparity,
        1.0 / cv2.resize((1.0 / first[0].depth)[0, 0].numpy(), (FRAME_W, FRAME_H)),
        rtol=1e-5,
    )
    # a student checkpoint also runs as the single-frame teacher
    assert (
        run_predict(folder, tmp_path / "t", checkpoints / "student.pt", network="teacher", progress=False).network
        == "teacher"
    )


def test_video_input(checkpoints, frames, tmp_path):
    _, images = frames
    video = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (FRAME_W, FRAME_H))
    for img in images:
        writer.write(cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    writer.release()
    summary = run_predict(
        video, tmp_path / "out", checkpoints / "student.pt", formats=("png16",), depth_scale=30.0, progress=False
    )
    assert summary.frames == 3
    assert sorted(p.name for p in summary.files) == sorted(
        f"frame_{i:06d}_{k}.png" for i in range(3) for k in ("depth", "preview")
    )


def test_png16_convention_and_preview_range():
    depth = np.array([[0.0, 1.0 / 256, 1.0], [10.5, 300.0, np.nan]])
    png = depth_to_png16(depth)
    assert png.dtype == np.uint16 and png.tolist() == [[0, 1, 256], [2688, 65535, 0]]
    assert png16_to_depth(png)[1, 0] == pytest.approx(10.5)
    rgb = colourise_disparity(np.linspace(0, 1, 100).reshape(10, 10))
    assert rgb.shape == (10, 10, 3) and rgb.dtype == np.uint8
    assert np.array_equal(rgb[-1, -1], rgb[-1, -5])  # above the 95th percentile: saturated


def test_user_errors(checkpoints, frames, tmp_path, capsys):
    folder, _ = frames
    (tmp_path / "empty").mkdir()
    (tmp_path / "bad.mp4").write_text("not a video")
    with pytest.raises(FileNotFoundError, match="checkpoint"):
        run_predict(folder, tmp_path / "o", tmp_path / "missing.pt", progress=False)
    with pytest.raises(PredictError, match="no images"):
        run_predict(tmp_path / "empty", tmp_path / "o", checkpoints / "teacher.pt", progress=False)
    with pytest.raises(PredictError, match="cannot open the video"):
        run_predict(tmp_path / "bad.mp4", tmp_path / "o", checkpoints / "teacher.pt", progress=False)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        run_predict(tmp_path / "nothing_here", tmp_path / "o", checkpoints / "teacher.pt", progress=False)
    with pytest.raises(CheckpointError, match="no model description"):
        run_predict(folder, tmp_path / "o", checkpoints / "bare.pt", progress=False)
    with pytest.raises(PredictError, match="needs a student checkpoint"):
        run_predict(folder, tmp_path / "o", checkpoints / "teacher.pt", network="student", progress=False)
    with pytest.raises(PredictError, match="multiples of 32"):
        DepthPredictor.from_checkpoint(checkpoints / "teacher.pt", height=60)
    (tmp_path / "text.pt").write_text("garbage")
    with pytest.raises(CheckpointError, match="unreadable"):
        run_predict(folder, tmp_path / "o", tmp_path / "text.pt", progress=False)
    # the CLI prints one line and exits with 2
    assert (
        cli_main(
            [
                "predict",
                str(tmp_path / "empty"),
                "--checkpoint",
                str(checkpoints / "teacher.pt"),
                "--out",
                str(tmp_path / "o"),
            ]
        )
        == 2
    )
    assert "umdepth predict: error:" in capsys.readouterr().err
    assert (
        cli_main(
            [
                "predict",
                str(folder),
                "--checkpoint",
                str(checkpoints / "teacher.pt"),
                "--out",
                str(tmp_path / "ok"),
                "--quiet",
                "--no-preview",
            ]
        )
        == 0
    )
    assert sorted(p.name for p in (tmp_path / "ok").iterdir())[:2] == [
        "img_00_depth_relative.npz",
        "img_01_depth_relative.npz",
    ]
    sub = argparse.ArgumentParser().add_subparsers()
    register(sub)
    assert "predict" in sub.choices


# ------------------------------------------------------------------------------ precision ----
#: bf16 autocast vs fp32 on the tiny untrained networks (8-bit mantissa: about 4e-3 per rounding;
#: measured here: max relative disparity difference 8e-3, median 2e-3, log-variance 1.2e-2).
BF16_DISP_MAX_REL, BF16_DISP_MEDIAN_REL, BF16_LOG_VAR_ABS = 3e-2, 1e-2, 0.1


def _rel(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.abs(a / b - 1.0)


@pytest.mark.parametrize("network", ["teacher", "student"])
def test_bf16_and_channels_last_stay_within_tolerance_of_fp32(checkpoints, frames, network):
    _, images = frames
    ref = DepthPredictor.from_checkpoint(checkpoints / f"{network}.pt")
    exact = ref(images[2], images[1])
    for channels_last in (False, True):
        bf16 = DepthPredictor.from_checkpoint(
            checkpoints / f"{network}.pt", precision="bf16", channels_last=channels_last
        )
        got = bf16(images[2], images[1])
        assert got.depth.dtype == np.float32 and got.depth.shape == exact.depth.shape
        rel = _rel(got.disparity, exact.disparity)
        assert rel.max() <= BF16_DISP_MAX_REL and np.median(rel) <= BF16_DISP_MEDIAN_REL
        assert rel.max() > 0  # autocast really ran in bf16 (an fp32 run would be bit-equal)
        assert np.allclose(got.depth * got.disparity, 1.0, rtol=1e-5)
        if network == "student":
            assert np.abs(got.log_variance - exact.log_variance).max() <= BF16_LOG_VAR_ABS
    # channels_last alone is a layout change: fp32 numbers to rounding
    cl = DepthPredictor.from_checkpoint(checkpoints / f"{network}.pt", channels_last=True)(images[2], images[1])
    assert _rel(cl.disparity, exact.disparity).max() <= 1e-5


def test_precision_option_errors_and_cli_flags(checkpoints, frames, tmp_path, capsys):
    folder, images = frames
    with pytest.raises(PredictError, match="precision: expected one of fp32, bf16, got 'fp16'"):
        DepthPredictor.from_checkpoint(checkpoints / "teacher.pt", precision="fp16")  # type: ignore[arg-type]
    with pytest.raises(PredictError, match="precision"):
        run_predict(folder, tmp_path / "o", checkpoints / "teacher.pt", precision="half", progress=False)  # type: ignore[arg-type]
    assert not (tmp_path / "o").exists()  # refused before anything was read or written
    args = [
        "predict",
        str(folder),
        "--checkpoint",
        str(checkpoints / "student.pt"),
        "--out",
        str(tmp_path / "bf"),
        "--quiet",
        "--no-preview",
        "--format",
        "npz",
        "--precision",
        "bf16",
        "--channels-last",
    ]
    assert cli_main(args) == 0
    with np.load(tmp_path / "bf" / "img_02_depth_relative.npz") as z:
        expected = DepthPredictor.from_checkpoint(checkpoints / "student.pt", precision="bf16", channels_last=True)(
            images[2], images[1]
        )
        assert np.allclose(z["depth"], expected.depth)
    with pytest.raises(SystemExit) as exc:  # argparse refuses an unknown precision with status 2
        cli_main(
            [
                "predict",
                str(folder),
                "--checkpoint",
                str(checkpoints / "teacher.pt"),
                "--out",
                str(tmp_path / "x"),
                "--precision",
                "fp16",
            ]
        )
    assert exc.value.code == 2 and "invalid choice: 'fp16'" in capsys.readouterr().err
