"""Every profile and every ablation / baseline config instantiates; the pipeline sections' rules hold.

Configs only (and the smoke profile's tiny networks, built but never run), so this file is fast.
"""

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
from umdepth.losses import ObjectiveConfig
from umdepth.models.build import (
    paper_pose_config,
    paper_student_config,
    paper_teacher_config,
    with_overrides,
)
from umdepth.schema import ConfigError, from_dict, to_dict
from umdepth.stages.sections import VariantConfig, flatten_overrides, nest_overrides, parse_resolution

PROFILES = ("embedded", "smoke", "paper")


@pytest.fixture(scope="module")
def profiles() -> dict[str, Params]:
    return {name: profile_params(name) for name in PROFILES}


def test_every_profile_is_available_and_round_trips_through_params_yaml(profiles, tmp_path):
    assert set(PROFILES) <= set(available_profiles())
    for name, params in profiles.items():
        text = render_params_yaml(params)
        assert from_dict(Params, merge_onto_defaults(Params, yaml.safe_load(text))) == params, name
        path = tmp_path / f"{name}.yaml"
        assert apply_profile(name, path) == params
        assert load_params(path) == params


def test_every_ablation_and_baseline_builds_its_student_and_objective(profiles):
    for name, params in profiles.items():
        base = params.models.student
        variants = {
            **{f"ablations.{k}": v for k, v in params.ablations.items()},
            "baselines.manydepth": params.baselines.manydepth,
        }
        for where, variant in variants.items():
            student = variant.student_config(base)
            objective = variant.objective_config(params.training.student.objective)
            assert objective.terms == variant.terms, (name, where)
            for key, value in variant.overrides().items():  # every override landed where it says
                node = student
                for part in key.split("."):
                    node = getattr(node, part)
                assert node == value, (name, where, key)
            if "uncertainty" in objective.terms:
                assert student.decoder == "pbu_hrnet" and student.pbu.uncertainty, (name, where)


def test_ablation_rows_are_the_papers_table_iv_rows(profiles):
    """params.yaml's ``ablations`` is the one definition of a row: each switches off what Table IV's row removes."""
    emb = profiles["embedded"]
    full = ("photometric", "smoothness", "consistency", "triplet", "uncertainty")
    assert sorted(emb.ablations) == sorted(
        ["no_flow", "no_uncertainty", "uncertainty_no_refine", "no_prompt", "resnet34"]
    )
    for name, params in profiles.items():
        rows = {row: (v.overrides(), v.terms) for row, v in params.ablations.items()}
        assert rows["no_flow"] == ({}, tuple(t for t in full if t != "triplet")), name
        assert rows["no_uncertainty"] == (
            {"pbu.uncertainty": False, "pbu.refine": False},
            tuple(t for t in full if t != "uncertainty"),
        ), name
        assert rows["uncertainty_no_refine"] == ({"pbu.refine": False}, full), name
        assert rows["no_prompt"] == ({"pbu.prompt": False}, full), name
        assert rows["resnet34"][0]["encoder.name"] == "resnet34" and rows["resnet34"][1] == full, name
    assert emb.baselines.manydepth.terms == ("photometric", "smoothness", "consistency")
    assert emb.baselines.manydepth.student_config(emb.models.student).decoder == "plain"
    assert {r.model for r in emb.report.ablation_rows} == {f"ablation_{k}" for k in emb.ablations} | {"student"}


def test_paper_profile_holds_the_papers_values(profiles):
    p = profiles["paper"]
    # the one departure: bins over the adaptive matching range, the paper's fixed [0.1, 100] has no
    # meaning on a self-supervised depth scale (docs/decisions.md, "Bin widths, count and range")
    student = with_overrides(
        paper_student_config("data/weights/groupmamba_tiny_imagenet.pth"), {"pbu.bin_range": "cost_volume"}
    )
    assert p.models.student == student
    assert p.models.teacher == paper_teacher_config("data/weights/resnet18_imagenet.pth")
    assert p.models.pose == paper_pose_config("data/weights/resnet18_imagenet.pth")
    assert p.models.flow.method == "rpknet" and p.models.flow.rpknet_weights
    kitti = p.training.student
    assert (kitti.width, kitti.height, p.training.cityscapes.width, p.training.cityscapes.height) == (
        640,
        192,
        416,
        128,
    )
    assert (kitti.train.batch_size, kitti.train.lr, kitti.train.epochs, p.training.cityscapes.train.epochs) == (
        12,
        1e-4,
        20,
        5,
    )
    assert (
        kitti.train.lr_decay_at == 0.75 and kitti.train.freeze_at == 0.75 and p.training.teacher.train.freeze_at is None
    )
    assert p.report.extra_resolutions == ("1024x320",) and p.data.kitti_raw.source == "real"
    resnet34 = p.ablations["resnet34"].student_config(p.models.student)
    assert resnet34.encoder.name == "resnet34" and resnet34.encoder.width == 1.0


def test_smoke_networks_of_every_variant_are_built_and_accept_their_objective(profiles):
    from umdepth.training.student_step import make_student_step
    from umdepth.training.student_system import build_student_system

    s = profiles["smoke"]
    for variant in (*s.ablations.values(), s.baselines.manydepth, VariantConfig()):
        system = build_student_system(s.models.teacher, s.models.pose, variant.student_config(s.models.student))
        make_student_step(
            system, variant.objective_config(s.training.student.objective), step_cfg=s.training.student.step
        )


def test_a_partial_section_keeps_that_sections_defaults_and_mappings_are_replaced():
    rows = {**to_dict(Params().ablations), "no_flow": {"model": {}}}
    merged = merge_onto_defaults(Params, {"training": {"teacher": {"train": {"max_steps": 7}}}, "ablations": rows})
    params = from_dict(Params, merged)
    teacher = params.training.teacher.train
    assert teacher.max_steps == 7 and teacher.freeze_at is None  # not TrainConfig's own 0.75
    assert teacher.batch_size == Params().training.teacher.train.batch_size
    # a row is a value: given without terms it gets VariantConfig's (all five), not the default row's
    assert params.ablations["no_flow"].terms == ObjectiveConfig().terms != Params().ablations["no_flow"].terms


def test_overrides_nested_and_dotted_are_the_same():
    dotted = {"pbu.prompt": False, "encoder.name": "resnet18", "decoder": "plain"}
    assert flatten_overrides(nest_overrides(dotted)) == dotted
    base = Params().models.student
    assert VariantConfig(model=nest_overrides(dotted)).student_config(base) == VariantConfig(
        model=dotted
    ).student_config(base)
    with pytest.raises(ConfigError, match="pbu.prompt: given twice"):
        VariantConfig(model={"pbu.prompt": False, "pbu": {"prompt": True}}).overrides()


@pytest.mark.parametrize(
    ("change", "match"),
    [
        (
            {"ablations": {"bad": {"model": {"pbu": {"no_such": 1}}, "terms": ["photometric"]}}},
            r"ablations\.bad\.model: .*no_such: unknown key",
        ),
        (
            {"ablations": {"no_prompt": {"model": {"pbu": {"uncertainty": False, "refine": False}}}}},
            r"ablations\.no_prompt\.terms: 'uncertainty' needs",
        ),
        ({"ablations": {"no_prompt": {"colour": 1}}}, r"ablations\.no_prompt\.colour: unknown key"),
        ({"ablations": {"x": {"terms": ["photometric", "photometric"]}}}, r"ablations\.x\.terms: expected distinct"),
        ({"report": {"seeds": []}}, r"report\.seeds: .*at least one seed"),
        ({"report": {"seeded_models": ["student"]}}, r"report\.seeded_models"),
        ({"report": {"extra_resolutions": ["1000x300"]}}, r"report\.extra_resolutions\[0\]: .*multiples of 32"),
        ({"report": {"kitti_rows": [{"model": "nope", "label": "x"}]}}, r"report\.kitti_rows: .*not \['nope'\]"),
        (
            {"training": {"teacher": {"train": {"freeze_at": 0.5}}}},
            r"training\.teacher\.train\.freeze_at: .*expected null",
        ),
        ({"training": {"student": {"height": 100}}}, r"training\.student\.height: expected a multiple of 32"),
        ({"evaluation": {"kitti": {"protocol": "nyu"}}}, r"evaluation\.kitti\.protocol: expected one of"),
        (
            {"training": {"student": {"init_student_from_kitti": True}}},
            r"training\.student\.init_student_from_kitti: .*expected false",
        ),
        (
            {"training": {"odometry": {"init_student_from_kitti": True}}},
            r"training\.odometry\.init_student_from_kitti: not wired",
        ),
        ({"report": {"seeds": [1]}}, r"training\.cityscapes\.init_student_from_kitti: .*seed 0"),
    ],
)
def test_bad_pipeline_params_fail_with_the_dotted_key(change, match):
    data = merge_onto_defaults(Params, change)
    with pytest.raises(ConfigError, match=match):
        from_dict(Params, data)


def test_an_ablation_row_without_a_report_row_is_an_error():
    rows = {**to_dict(Params().ablations), "extra": {"model": {}, "terms": ["photometric", "smoothness"]}}
    with pytest.raises(ConfigError, match=r"report\.ablation_rows: no row for ablation_extra"):
        from_dict(Params, merge_onto_defaults(Params, {"ablations": rows}))
    fewer = {k: v for k, v in to_dict(Params().ablations).items() if k != "no_prompt"}
    with pytest.raises(ConfigError, match=r"row ablation_no_prompt has no ablations\.no_prompt"):
        from_dict(Params, merge_onto_defaults(Params, {"ablations": fewer}))


def test_parse_resolution():
    assert parse_resolution("1024x320") == (1024, 320) and parse_resolution("640×192") == (640, 192)
    for bad in ("1024", "axb", "1000x320", "0x0"):
        with pytest.raises(ConfigError, match="res"):
            parse_resolution(bad, "res")


def test_params_yaml_of_the_repository_is_the_embedded_profile():
    """The committed params.yaml is what `umdepth config apply-profile embedded` writes."""
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "params.yaml"
    assert path.read_text() == render_params_yaml(profile_params("embedded"))


def test_the_embedded_defaults_are_the_dataclass_defaults():
    assert profile_params("embedded") == dataclasses.replace(Params(), profile="embedded")


def test_params_yaml_writes_the_shared_training_knobs_once_and_each_run_only_its_own():
    raw = yaml.safe_load(render_params_yaml(Params()))["training"]
    assert set(raw) == {"defaults", "teacher", "student", "odometry", "cityscapes"}
    assert set(raw["defaults"]) == {"train", "objective", "matching", "augment"}
    # the teacher's section holds no student-only knob, and only what differs from the defaults
    assert "triplet" not in raw["teacher"].get("objective", {})
    assert set(raw["teacher"]["objective"]) == {"terms", "photometric_mask"}
    assert raw["teacher"]["train"]["freeze_at"] is None and "batch_size" not in raw["teacher"]["train"]
    # a run's resolution, frames and validation are its own, written in full
    for run in ("teacher", "student", "odometry", "cityscapes"):
        assert {"height", "width", "validation"} <= set(raw[run])
    assert "step" in raw["student"] and "step" not in raw["defaults"]


def test_a_student_only_knob_in_training_defaults_leaves_the_teacher_alone():
    edited = {"training": {"defaults": {"objective": {"triplet": {"margin": 0.3}, "alpha": 0.5}}}}
    params = from_dict(Params, merge_onto_defaults(Params, edited))
    base = Params()
    assert params.training.teacher.objective.triplet == base.training.teacher.objective.triplet
    assert params.training.teacher.objective.alpha == 0.5  # a shared knob reaches the teacher
    for run in ("student", "odometry", "cityscapes"):
        objective = getattr(params.training, run).objective
        assert objective.triplet.margin == 0.3 and objective.alpha == 0.5


def test_a_runs_own_section_wins_over_training_defaults():
    edited = {"training": {"defaults": {"train": {"lr": 0.5}}, "odometry": {"train": {"lr": 0.25}}}}
    params = from_dict(Params, merge_onto_defaults(Params, edited))
    assert params.training.student.train.lr == 0.5 and params.training.teacher.train.lr == 0.5
    assert params.training.odometry.train.lr == 0.25


@pytest.mark.parametrize(
    ("defaults", "match"),
    [
        ({"height": 96}, r"training\.defaults\.height: not a shared knob .*training\.<run>\.height"),
        ({"train": {"lrr": 1.0}}, r"training\.defaults\.train\.lrr: unknown key"),
        ({"train": {"batch_size": 0}}, r"training\.defaults\.train\.batch_size: expected"),
        ([1, 2], r"training\.defaults: expected a mapping"),
    ],
)
def test_bad_training_defaults_are_named_by_their_key(defaults, match):
    with pytest.raises(ConfigError, match=match):
        from_dict(Params, merge_onto_defaults(Params, {"training": {"defaults": defaults}}))


def test_the_dvc_stages_list_exactly_what_each_run_reads_of_training():
    from umdepth.config.objective import TEACHER_OBJECTIVE_KEYS

    stages = yaml.safe_load((Path(__file__).resolve().parents[1] / "dvc.yaml").read_text())["stages"]
    teacher = [p for p in stages["train_teacher"]["params"] if str(p).startswith("training.")]
    assert teacher == [
        "training.defaults.train",
        "training.defaults.augment",
        *(f"training.defaults.objective.{k}" for k in TEACHER_OBJECTIVE_KEYS),
        "training.teacher",
    ]
    for stage, run in (
        ("train_student", "student"),
        ("train_odometry", "odometry"),
        ("train_cityscapes", "cityscapes"),
    ):
        listed = [p for p in stages[stage]["params"] if str(p).startswith("training.")]
        assert listed == ["training.defaults", f"training.{run}"], stage
