"""params.yaml, profiles and overrides: every profile instantiates; errors name the dotted key."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from umdepth.config import (
    Params,
    apply_profile,
    available_profiles,
    load_params,
    profile_params,
    render_params_yaml,
)
from umdepth.schema import ConfigError, from_dict

REPO = Path(__file__).resolve().parents[1]


def test_repo_params_yaml_parses():
    params = load_params(REPO / "params.yaml")
    assert params.profile in available_profiles(REPO / "params.yaml")


@pytest.mark.parametrize("name", ["embedded", "smoke", "paper"])
def test_every_profile_instantiates_and_round_trips(name, tmp_path):
    params = profile_params(name, REPO / "params.yaml")
    assert params.profile == name
    text = render_params_yaml(params)
    assert from_dict(Params, yaml.safe_load(text)) == params


def test_embedded_profile_is_the_dataclass_defaults():
    assert profile_params("embedded", REPO / "params.yaml") == Params()


def test_paper_profile_uses_real_data():
    params = profile_params("paper", REPO / "params.yaml")
    assert params.data.kitti_raw.source == "real"
    assert params.data.odometry.train_sequences == tuple(range(9))
    assert params.data.odometry.test_sequences == (9, 10)


def _write(tmp_path, data) -> Path:
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_wrong_type_error_names_dotted_key(tmp_path):
    path = _write(tmp_path, {"data": {"synthetic": {"kitti_raw": {"frames_per_drive": "ten"}}}})
    with pytest.raises(ConfigError) as info:
        load_params(path)
    assert str(info.value).endswith('data.synthetic.kitti_raw.frames_per_drive: expected int, got "ten"')
    assert str(path) in str(info.value)


def test_out_of_range_and_unknown_key(tmp_path):
    with pytest.raises(ConfigError, match=r"data.synthetic.kitti_raw.frames_per_drive: expected int >= 3 and <= 10000, got 2"):
        load_params(_write(tmp_path, {"data": {"synthetic": {"kitti_raw": {"frames_per_drive": 2}}}}))
    with pytest.raises(ConfigError, match=r"data.kitti_raw.sorce: unknown key"):
        load_params(_write(tmp_path, {"data": {"kitti_raw": {"sorce": "real"}}}))


def test_real_source_requires_paths(tmp_path):
    with pytest.raises(ConfigError, match=r'data.kitti_raw.root: required when source is "real"'):
        load_params(_write(tmp_path, {"data": {"kitti_raw": {"source": "real"}}}))
    with pytest.raises(ConfigError, match=r"data.odometry.test_sequences: expected no overlap"):
        load_params(_write(tmp_path, {"data": {"odometry": {"train_sequences": [0, 9], "test_sequences": [9]}}}))


def test_overrides_apply_last(tmp_path):
    path = _write(tmp_path, {})
    params = load_params(path, ["data.synthetic.seed=7", "tracking.enabled=false"])
    assert params.data.synthetic.seed == 7 and params.tracking.enabled is False
    with pytest.raises(ConfigError, match="expected KEY.PATH=VALUE"):
        load_params(path, ["data.synthetic.seed"])


def test_apply_profile_writes_complete_documented_file(tmp_path):
    (tmp_path / "profiles").mkdir()
    (tmp_path / "profiles" / "tiny.yaml").write_text("data: {synthetic: {seed: 3}}\n")
    path = tmp_path / "params.yaml"
    params = apply_profile("tiny", path)
    text = path.read_text()
    assert "seed: 3" in text and "# master seed" in text
    assert load_params(path) == params
    with pytest.raises(ConfigError, match=r'no overlay .*nope.yaml .*got "nope"'):
        apply_profile("nope", path)
    assert load_params(path) == params  # a failed switch leaves the file as it was


def test_malformed_yaml_names_file(tmp_path):
    path = tmp_path / "params.yaml"
    path.write_text("data: [unclosed\n")
    with pytest.raises(ConfigError, match="params.yaml: not valid YAML"):
        load_params(path)
    with pytest.raises(ConfigError, match="file not found"):
        load_params(tmp_path / "missing.yaml")
