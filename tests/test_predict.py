"""``umdepth predict`` end to end on a few synthetic frames with freshly initialised tiny checkpoints:
teacher and student (previous frame), image folder and video, file formats (16-bit PNG = depth * 256,
npz, magma preview), and the user errors."""

from __future__ import annotations

import argparse

import cv2
import numpy as np
import pytest
import torch

from umdepth.data.images import read_png_uint16, read_rgb, resize_image, write_image
from umdepth.cli import main as cli_main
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
    pbu=PBUHRNetConfig(channels=(4, 4, 8, 8, 8, 8), n_bins=8, bin_width_hidden=8, bin_logit_hidden=8, prompt_size=(2, 4), refine_hidden=4),
    cost_volume=CostVolumeConfig(num_depth_bins=8),
)
FRAME_H, FRAME_W = 48, 80  # any size: frames are resized to the network's 64 x 64 and back


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory):
    base = tmp_path_factory.mktemp("ckpt")
    seed_everything(0)
    teacher = TeacherSystem(build_teacher(TEACHER), build_pose(POSE))
    save_weights(base / "teacher.pt", teacher.state_dict(),
                 {"stage": "train_teacher", "config": {"model": model_description("teacher", teacher=TEACHER, pose=POSE, height=64, width=64)}})  # fmt: skip
    student = build_student_system(TEACHER, POSE, STUDENT)
    save_weights(base / "student.pt", student.state_dict(),
                 {"stage": "train_student", "config": {"model": model_description("student", teacher=TEACHER, pose=POSE, student=STUDENT, height=64, width=64)}})  # fmt: skip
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


def test_teacher_on_a_folder_writes_png16_npz_and_preview(checkpoints, frames, tmp_path):
    folder, _ = frames
    summary = run_predict(folder, tmp_path, checkpoints / "teacher.pt", progress=False)
    assert summary.frames == 3 and summary.network == "teacher" and len(summary.files) == 9
    png = read_png_uint16(tmp_path / "img_01_depth.png")
    with np.load(tmp_path / "img_01_depth.npz") as z:
        depth, disp = z["depth"], z["disparity"]
    assert png.shape == depth.shape == (FRAME_H, FRAME_W)  # the frame's own size
    assert np.all(depth > 0) and np.allclose(depth * disp, 1.0, rtol=1e-5)
    assert np.abs(png16_to_depth(png) - depth).max() <= 0.5 / 256 + 1e-6  # depth * 256, rounded
    preview = read_rgb(tmp_path / "img_01_preview.png")
    assert preview.shape == (FRAME_H, FRAME_W, 3) and len(np.unique(preview.reshape(-1, 3), axis=0)) > 1


def test_student_reads_the_previous_frame(checkpoints, frames, tmp_path):
    folder, images = frames
    summary = run_predict(folder, tmp_path, checkpoints / "student.pt", formats=("npz",), preview=False, progress=False)
    assert summary.network == "student" and sorted(p.name for p in summary.files) == [f"img_{i:02d}_depth.npz" for i in range(3)]
    predictor = DepthPredictor.from_checkpoint(checkpoints / "student.pt")
    with np.load(tmp_path / "img_02_depth.npz") as z:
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
    assert np.allclose(1.0 / predictor(images[0]).disparity, 1.0 / cv2.resize((1.0 / first[0].depth)[0, 0].numpy(), (FRAME_W, FRAME_H)), rtol=1e-5)
    # a student checkpoint also runs as the single-frame teacher
    assert run_predict(folder, tmp_path / "t", checkpoints / "student.pt", network="teacher", progress=False).network == "teacher"


def test_video_input(checkpoints, frames, tmp_path):
    _, images = frames
    video = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (FRAME_W, FRAME_H))
    for img in images:
        writer.write(cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    writer.release()
    summary = run_predict(video, tmp_path / "out", checkpoints / "student.pt", formats=("png16",), progress=False)
    assert summary.frames == 3
    assert sorted(p.name for p in summary.files) == sorted(f"frame_{i:06d}_{k}.png" for i in range(3) for k in ("depth", "preview"))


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
    assert cli_main(["predict", str(tmp_path / "empty"), "--checkpoint", str(checkpoints / "teacher.pt"), "--out", str(tmp_path / "o")]) == 2
    assert "umdepth predict: error:" in capsys.readouterr().err
    assert cli_main(["predict", str(folder), "--checkpoint", str(checkpoints / "teacher.pt"), "--out", str(tmp_path / "ok"), "--quiet", "--no-preview"]) == 0
    assert sorted(p.name for p in (tmp_path / "ok").iterdir())[:2] == ["img_00_depth.npz", "img_00_depth.png"]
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
        bf16 = DepthPredictor.from_checkpoint(checkpoints / f"{network}.pt", precision="bf16", channels_last=channels_last)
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
    args = ["predict", str(folder), "--checkpoint", str(checkpoints / "student.pt"), "--out", str(tmp_path / "bf"), "--quiet",
            "--no-preview", "--format", "npz", "--precision", "bf16", "--channels-last"]
    assert cli_main(args) == 0
    with np.load(tmp_path / "bf" / "img_02_depth.npz") as z:
        expected = DepthPredictor.from_checkpoint(checkpoints / "student.pt", precision="bf16", channels_last=True)(images[2], images[1])
        assert np.allclose(z["depth"], expected.depth)
    with pytest.raises(SystemExit) as exc:  # argparse refuses an unknown precision with status 2
        cli_main(["predict", str(folder), "--checkpoint", str(checkpoints / "teacher.pt"), "--out", str(tmp_path / "x"), "--precision", "fp16"])
    assert exc.value.code == 2 and "invalid choice: 'fp16'" in capsys.readouterr().err
