"""Flow teachers: DIS on pairs with known motion, the oracle, RPKNet's error paths, the config."""

from __future__ import annotations

import sys

import cv2
import numpy as np
import pytest

from umdepth.models.flow import DISFlow, FlowConfig, FlowProvider, OracleFlow, build_flow_provider
from umdepth.schema import ConfigError, from_dict


def _texture(h: int = 192, w: int = 640, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    noise = rng.random((h, w, 3)).astype(np.float32)
    img = cv2.GaussianBlur(noise, (0, 0), 1.5)
    img = (img - img.min()) / (img.max() - img.min())
    return (img * 255).astype(np.uint8)


def _shifted(img: np.ndarray, dx: float, dy: float) -> np.ndarray:
    # content moves by (dx, dy): shifted(p + d) = img(p), so the flow img -> shifted is +d
    M = np.float32([[1, 0, dx], [0, 1, dy]])
    return cv2.warpAffine(img, M, (img.shape[1], img.shape[0]), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)


def _epe(flow: np.ndarray, true: np.ndarray, margin: int = 16) -> float:
    diff = (flow - true)[margin:-margin, margin:-margin]
    return float(np.sqrt((diff**2).sum(-1)).mean())


@pytest.mark.parametrize("shift", [(3.0, -2.0), (1.5, 0.75)], ids=["integer", "subpixel"])
@pytest.mark.parametrize("preset", ["medium", "fast", "ultrafast"])
def test_dis_recovers_known_translation(shift, preset):
    img_t = _texture()
    img_ref = _shifted(img_t, *shift)
    flow = DISFlow(preset)(img_t, img_ref)
    assert flow.shape == (192, 640, 2) and flow.dtype == np.float32
    true = np.broadcast_to(np.float32(shift), flow.shape)
    epe = _epe(flow, true)
    print(f"DIS {preset} shift {shift}: EPE {epe:.3f} px")
    assert epe < (0.15 if preset == "medium" else 0.3)


def test_dis_direction_is_t_to_ref():
    img_t = _texture(seed=1)
    img_ref = _shifted(img_t, 4.0, 0.0)
    forward = DISFlow()(img_t, img_ref)
    backward = DISFlow()(img_ref, img_t)
    assert np.median(forward[..., 0]) == pytest.approx(4.0, abs=0.1)
    assert np.median(backward[..., 0]) == pytest.approx(-4.0, abs=0.1)


def test_dis_on_synthetic_world_pair():
    """A rendered pair of the synthetic world (frame 2 -> 1, 96x320, the camera drives ~1 m) against its
    true flow; the oracle returns that truth exactly."""
    from umdepth.data.synthetic import Rig, SceneConfig, make_drive

    drive = make_drive(SceneConfig(), Rig.kitti_like(320, 96), num_frames=3, seed=0)
    cur, prev = drive.render(2), drive.render(1)
    true, valid = drive.flow(2, 1), drive.flow_valid(2, 1)
    flow = DISFlow("medium")(cur.rgb, prev.rgb)
    err = np.sqrt(((flow - true) ** 2).sum(-1))
    epe, epe_textured = float(err[valid].mean()), float(err[valid & ~cur.textureless].mean())
    print(
        f"DIS medium on a rendered pair: EPE {epe:.2f} px ({epe_textured:.2f} textured) "
        f"over {valid.mean():.0%} valid px, "
        f"true flow up to {np.abs(true[valid]).max():.1f} px"
    )
    assert epe < 2.5
    zero = float(np.sqrt((true**2).sum(-1))[valid].mean())
    assert epe < 0.5 * zero  # far better than predicting no motion
    oracle = OracleFlow(drive)
    np.testing.assert_array_equal(oracle(cur.rgb, prev.rgb, frames=(2, 1)), true)


def test_oracle_returns_truth_and_needs_frames():
    class Truth:
        def flow(self, i, j):
            return np.full((4, 6, 2), i - j, np.float64)

    img = np.zeros((4, 6, 3), np.uint8)
    oracle = OracleFlow(Truth())
    out = oracle(img, img, frames=(5, 4))
    assert out.dtype == np.float32 and (out == 1).all()
    with pytest.raises(ValueError, match="frames"):
        oracle(img, img)
    with pytest.raises(TypeError, match="flow"):
        OracleFlow(object())
    with pytest.raises(ValueError, match="expected flow of shape"):
        oracle(np.zeros((5, 6, 3), np.uint8), np.zeros((5, 6, 3), np.uint8), frames=(1, 0))


def test_input_validation():
    dis = DISFlow()
    img = np.zeros((8, 8, 3), np.uint8)
    with pytest.raises(ValueError, match="img_t"):
        dis(img.astype(np.float32), img)
    with pytest.raises(ValueError, match="img_ref"):
        dis(img, img[..., 0])
    with pytest.raises(ValueError, match="same size"):
        dis(img, np.zeros((8, 9, 3), np.uint8))
    with pytest.raises(TypeError, match="numpy"):
        dis([[0]], img)
    with pytest.raises(ValueError, match="preset"):
        DISFlow("slow")


def test_rpknet_error_paths(tmp_path, monkeypatch):
    from umdepth.models.flow.rpknet import RPKNetFlow, RPKNetUnavailable

    with pytest.raises(FileNotFoundError, match="checkpoint path"):
        RPKNetFlow(None)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        RPKNetFlow(tmp_path / "missing.ckpt")
    weights = tmp_path / "rpknet.ckpt"
    weights.write_bytes(b"not really a checkpoint")
    monkeypatch.setitem(sys.modules, "ptlflow", None)  # make the import fail even if it is installed
    with pytest.raises(RPKNetUnavailable, match="ptlflow"):
        RPKNetFlow(weights)
    with pytest.raises(RPKNetUnavailable, match="ptlflow"):
        build_flow_provider(FlowConfig(method="rpknet", rpknet_weights=str(weights)))


def test_flow_config_and_builder():
    assert isinstance(build_flow_provider(FlowConfig()), DISFlow)
    assert build_flow_provider(from_dict(FlowConfig, {"dis_preset": "fast"})).preset == "fast"
    with pytest.raises(ConfigError, match="rpknet_weights"):
        from_dict(FlowConfig, {"method": "rpknet"})
    with pytest.raises(ConfigError, match="dis_preset"):
        from_dict(FlowConfig, {"dis_preset": "slow"})
    with pytest.raises(ValueError, match="truth"):
        build_flow_provider(FlowConfig(method="oracle"))
    assert isinstance(
        build_flow_provider(FlowConfig(method="oracle"), truth=type("T", (), {"flow": lambda s, i, j: None})()),
        FlowProvider,
    )
