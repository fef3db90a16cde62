"""params.yaml, profiles and overrides: every profile instantiates; errors name the dotted key."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import yaml

from umdepth.config import (
    Params,
    apply_profile,
    available_profiles,
    load_params,
    merge_onto_defaults,
    profile_params,
    render_params_yaml,
)
from umdepth.schema import ConfigError, from_dict

REPO = Path(__file__).resolve().parents[1]


def test_repo_params_yaml_parses():
    params = load_params(REPO / "params.yaml")
    assert params.profile in available_profiles(REPO / "params.yaml")


@pytest.mark.parametrize("name", ["embedded", "embedded-bf16", "smoke", "paper", "paper-fp32", "claims"])
def test_every_profile_instantiates_and_round_trips(name, tmp_path):
    params = profile_params(name, REPO / "params.yaml")
    assert params.profile == name
    text = render_params_yaml(params)
    assert from_dict(Params, merge_onto_defaults(Params, yaml.safe_load(text))) == params


def test_embedded_profile_is_the_dataclass_defaults():
    assert profile_params("embedded", REPO / "params.yaml") == Params()


def test_paper_profile_uses_real_data():
    params = profile_params("paper", REPO / "params.yaml")
    assert params.data.kitti_raw.source == "real"
    assert params.data.odometry.train_sequences == tuple(range(9))
    assert params.data.odometry.test_sequences == (9, 10)


def test_paper_fp32_is_paper_with_every_run_in_exact_fp32():
    paper, exact = profile_params("paper", REPO / "params.yaml"), profile_params("paper-fp32", REPO / "params.yaml")
    runs = ("teacher", "student", "odometry", "cityscapes")
    assert all(
        getattr(paper.training, r).train.precision == "bf16" and getattr(paper.training, r).train.channels_last
        for r in runs
    )
    assert all(
        getattr(exact.training, r).train.precision == "fp32" and not getattr(exact.training, r).train.channels_last
        for r in runs
    )
    as_fp32 = {r: dataclasses.replace(getattr(paper.training, r), train=getattr(exact.training, r).train) for r in runs}
    assert (
        dataclasses.replace(paper, profile="paper-fp32", training=dataclasses.replace(paper.training, **as_fp32))
        == exact
    )


def test_embedded_bf16_is_embedded_with_every_run_in_bf16_channels_last():
    base, fast = profile_params("embedded", REPO / "params.yaml"), profile_params("embedded-bf16", REPO / "params.yaml")
    runs = ("teacher", "student", "odometry", "cityscapes")
    assert all(
        getattr(fast.training, r).train.precision == "bf16" and getattr(fast.training, r).train.channels_last
        for r in runs
    )
    as_bf16 = {r: dataclasses.replace(getattr(base.training, r), train=getattr(fast.training, r).train) for r in runs}
    assert (
        dataclasses.replace(base, profile="embedded-bf16", training=dataclasses.replace(base.training, **as_bf16))
        == fast
    )


def test_profile_extends_merges_mappings_and_replaces_lists(tmp_path):
    (tmp_path / "profiles").mkdir()
    (tmp_path / "profiles" / "base.yaml").write_text(
        'data: {synthetic: {seed: 3, kitti_raw: {dates: ["2011_09_26", "2011_09_28"]}}}\n'
    )
    (tmp_path / "profiles" / "child.yaml").write_text(
        'extends: base\ndata: {synthetic: {kitti_raw: {dates: ["2011_09_29"]}}}\n'
    )
    (tmp_path / "profiles" / "grandchild.yaml").write_text("extends: child\ntracking: {enabled: false}\n")
    params = profile_params("grandchild", tmp_path / "params.yaml")
    assert params.profile == "grandchild" and params.tracking.enabled is False
    assert params.data.synthetic.seed == 3  # from base, two levels down
    assert params.data.synthetic.kitti_raw.dates == ("2011_09_29",)  # the child's list replaces the base's


def test_profile_extends_errors_name_the_file(tmp_path):
    (tmp_path / "profiles").mkdir()
    (tmp_path / "profiles" / "a.yaml").write_text("extends: b\n")
    (tmp_path / "profiles" / "b.yaml").write_text("extends: a\n")
    (tmp_path / "profiles" / "lost.yaml").write_text("extends: nowhere\n")
    (tmp_path / "profiles" / "odd.yaml").write_text("extends: [a, b]\n")
    with pytest.raises(ConfigError, match=r"a.yaml: extends: profiles extend each other in a circle \(a -> b -> a\)"):
        profile_params("a", tmp_path / "params.yaml")
    with pytest.raises(ConfigError, match=r"extends of profile 'lost': no overlay .*nowhere.yaml .*got \"nowhere\""):
        profile_params("lost", tmp_path / "params.yaml")
    with pytest.raises(ConfigError, match=r"odd.yaml: extends: expected the name of another profile, got \['a', 'b'\]"):
        profile_params("odd", tmp_path / "params.yaml")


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
    with pytest.raises(
        ConfigError, match=r"data.synthetic.kitti_raw.frames_per_drive: expected int >= 3 and <= 10000, got 2"
    ):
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


def test_docs_params_md_is_generated_from_the_embedded_defaults():
    from umdepth.config import render_params_doc

    assert (REPO / "docs" / "params.md").read_text() == render_params_doc(Params()), (
        "docs/params.md is stale: regenerate it with `umdepth config doc > docs/params.md`"
    )


def test_config_doc_prints_the_params_documentation(capsys):
    from umdepth.cli import main

    assert main(["config", "doc", "--params", str(REPO / "params.yaml")]) == 0
    assert capsys.readouterr().out == (REPO / "docs" / "params.md").read_text()


def test_claims_profile_is_the_embedded_default_with_three_seeds_and_twice_the_student_budget():
    base, claims = profile_params("embedded", REPO / "params.yaml"), profile_params("claims", REPO / "params.yaml")
    assert claims.report.seeds == (0, 1, 2)
    student = claims.training.student
    assert (student.train.max_steps, student.train.epochs) == (2 * base.training.student.train.max_steps, 4)
    same_runs = dataclasses.replace(claims.training, student=base.training.student)
    assert same_runs == base.training  # the teacher, odometry and Cityscapes budgets are the embedded ones
    assert dataclasses.replace(claims, profile="embedded", report=base.report, training=base.training) == base
