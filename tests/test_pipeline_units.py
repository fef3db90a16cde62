"""The pieces of the pipeline stages that need no training: run layout, dvc.yaml consistency, the
training log, ``umdepth compare`` and the report's curve-stage resolution."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path
from types import SimpleNamespace

import pytest
import yaml

from umdepth.config import Params
from umdepth.reporting.mapping import default_mapping
from umdepth.schema import ConfigError
from umdepth.stages import compare
from umdepth.stages.common import TrainLog
from umdepth.stages.report import resolve_curve_stages, row_records
from umdepth.stages.runs import model_source

REPO = Path(__file__).resolve().parents[1]


def test_every_report_model_has_a_run_and_a_network():
    params = Params()
    mapping = default_mapping(params.report)
    for row in mapping.rows:
        for artifact in row.artifacts:
            model, seed = compare.split_artifact(artifact)
            src = model_source(model, seed)
            assert src.artifact == artifact
            assert src.network in ("teacher", "student", "pose")
    assert model_source("student", 1).run.directory == Path("artifacts/train_student/seed1")
    assert model_source("ablation_no_prompt", 0).run.stage == "train_ablation@no_prompt-0"
    assert model_source("student_1024x320", 2).run.directory == Path("artifacts/train_hires/student_1024x320/seed2")
    assert model_source("teacher_1024x320").run.weights == Path("artifacts/train_teacher_1024x320/model.pt")
    assert (
        model_source("cityscapes_teacher").network == "teacher" and model_source("odometry_teacher").network == "pose"
    )
    with pytest.raises(ConfigError, match="needs a seed"):
        model_source("student")
    with pytest.raises(ConfigError, match="not a seeded model"):
        model_source("teacher", 0)
    with pytest.raises(ConfigError, match="not a model of the pipeline"):
        model_source("monodepth3")


def test_dvc_yaml_stages_agree_with_the_run_layout():
    dvc = yaml.safe_load((REPO / "dvc.yaml").read_text())
    evaluated = next(v["evaluated"] for v in dvc["vars"] if "evaluated" in v)
    for model, item in evaluated.items():
        src = model_source(model)
        assert Path(item["weights"]) == src.run.weights, model
        assert item["metrics"] == ("odometry.json" if src.network == "pose" else "metrics.json"), model
    stages = dvc["stages"]
    assert stages["train_ablation"]["matrix"] == {"row": "${ablations}", "seed": "${report.seeds}"}
    assert "ablations.${item.row}" in stages["train_ablation"]["params"]
    assert "ablations" not in stages["train_student"]["params"]  # a row edit must not re-run the student
    for name in (
        "train_student",
        "train_baseline",
        "train_ablation",
        "train_teacher",
        "train_odometry",
        "train_cityscapes",
    ):
        outs = stages[name]["outs"] if "outs" in stages[name] else stages[name]["do"]["outs"]
        paths = [next(iter(o)) if isinstance(o, dict) else o for o in outs]
        # checkpoints/ is resume state, never an output (an uncached output would keep DVC from
        # restoring the stage); every output is cached and persist (a failing run leaves it in place)
        assert not any(p.endswith("/checkpoints") for p in paths), name
        assert any(p.endswith("/model.pt") for p in paths) and any(p.endswith("/train_log.jsonl") for p in paths), name
        for o in outs:
            assert (
                isinstance(o, dict)
                and next(iter(o.values())).get("persist") is True
                and next(iter(o.values())).get("cache", True)
            ), (name, o)
    reports = [next(iter(o)) if isinstance(o, dict) else o for o in stages["report"]["outs"]]
    assert "reports" not in reports and "reports/tables.md" in reports  # explicit outs: benchmarks live in reports/ too


def _end(step: int, total: int = 4, loss: float = 1.0):
    opt = SimpleNamespace(param_groups=[{"lr": 0.0}, {"lr": 1e-4}])
    return SimpleNamespace(
        step=step, epoch=0, total_steps=total, loss=loss, terms={"photometric": loss / 2}, optimizer=opt
    )


def test_train_log_writes_steps_and_validations_and_drops_lines_past_the_resume_step(tmp_path):
    log = TrainLog(tmp_path, log_every=2, resume_step=None)
    log.validation(0, {"abs_rel": 0.5})
    for s in range(1, 5):
        log(_end(s, loss=float(s)))
    log.validation(4, {"abs_rel": 0.3})
    log.close()
    recs = [json.loads(line) for line in (tmp_path / TrainLog.FILE).read_text().splitlines()]
    assert [r["step"] for r in recs] == [0, 2, 4, 4]
    assert recs[1] == {
        "step": 2,
        "epoch": 0,
        "loss/total": 2.0,
        "loss/photometric": 1.0,
        "lr": 1e-4,
    }  # the first non-frozen lr
    loss_rows = list(csv.DictReader(io.StringIO((tmp_path / TrainLog.LOSS_CSV).read_text())))
    assert [int(r["step"]) for r in loss_rows] == [2, 4] and float(loss_rows[1]["loss/total"]) == 4.0
    val_rows = list(csv.DictReader(io.StringIO((tmp_path / TrainLog.VAL_CSV).read_text())))
    assert [(int(r["step"]), float(r["val/abs_rel"])) for r in val_rows] == [(0, 0.5), (4, 0.3)]
    with log.live.open("a") as fh:
        fh.write('{"step": 5, "loss/tot')  # a line cut by a kill
    resumed = TrainLog(tmp_path, log_every=2, resume_step=2)
    resumed.close()
    assert [json.loads(line)["step"] for line in (tmp_path / TrainLog.FILE).read_text().splitlines()] == [0, 2]
    published = (tmp_path / TrainLog.FILE).read_text()
    failing = TrainLog(tmp_path, log_every=2, resume_step=None)  # a fresh run that then fails
    failing(_end(2))
    failing.close(publish=False)
    assert (tmp_path / TrainLog.FILE).read_text() == published  # the previous run's log is left in place
    TrainLog(tmp_path, log_every=2, resume_step=None).close()  # a fresh run that finishes starts the log over
    assert (tmp_path / TrainLog.FILE).read_text() == ""


def _metrics(root: Path, artifact: str, abs_rel: float, profile: str = "smoke") -> None:
    d = root / "evaluate" / artifact
    d.mkdir(parents=True)
    data = {
        "abs_rel": abs_rel,
        "rmse": 2 * abs_rel,
        "profile": profile,
        "dataset": "synthetic-KITTI",
        "resolution": [128, 64],
        "regions": {"dynamic": {"abs_rel": abs_rel + 1, "count": 3}},
        "uncertainty": {"ause_abs_rel": 0.01},
    }
    (d / "metrics.json").write_text(json.dumps(data))


def test_compare_reads_selects_aggregates_and_renders(tmp_path):
    for seed, v in ((0, 0.2), (1, 0.4)):
        _metrics(tmp_path, f"ablation_no_prompt@seed{seed}", v)
        _metrics(tmp_path, f"student@seed{seed}", v / 2)
    _metrics(tmp_path, "teacher", 0.5, profile="embedded")
    rows = compare.rows_from_artifacts(tmp_path)
    assert {r.artifact for r in rows} == {
        "ablation_no_prompt@seed0",
        "ablation_no_prompt@seed1",
        "student@seed0",
        "student@seed1",
        "teacher",
    }
    assert (
        rows[0].metrics["regions/dynamic/abs_rel"] == pytest.approx(1.2)
        and rows[0].metrics["uncertainty/ause_abs_rel"] == 0.01
    )
    picked = compare.select_rows(rows, models=["ablation_no_prompt", "student"], profile="smoke", seeds=[1])
    assert [r.artifact for r in picked] == ["ablation_no_prompt@seed1", "student@seed1"]
    agg = compare.aggregate_rows(compare.select_rows(rows, models=["student"]))
    assert len(agg) == 1 and agg[0].n_seeds == 2 and agg[0].metrics["abs_rel"] == pytest.approx(0.15)
    assert agg[0].std["abs_rel"] == pytest.approx(
        0.1 / 2**0.5, rel=1e-9
    )  # sample std of 0.1, 0.2: |0.1 - 0.2| / sqrt(2)
    text = compare.render_table(agg + picked, ["abs_rel", "rmse"])
    assert "0.1500 ± 0.0707" in text and text.splitlines()[0].split()[:2] == ["model", "seed"]
    out = list(csv.DictReader(io.StringIO(compare.render_csv(picked, ["abs_rel"]))))
    assert [float(r["abs_rel"]) for r in out] == [0.4, 0.2] and out[0]["seed"] == "1"
    assert compare.split_artifact("student_1024x320@seed3") == ("student_1024x320", 3)


def test_curve_stages_resolve_to_the_first_seed_folder(tmp_path):
    (tmp_path / "train_teacher").mkdir()
    (tmp_path / "train_teacher" / "train_log.jsonl").write_text("")
    (tmp_path / "train_student" / "seed2").mkdir(parents=True)
    (tmp_path / "train_student" / "seed2" / "train_log.jsonl").write_text("")
    assert resolve_curve_stages(("train_teacher", "train_student", "nowhere"), (2, 3), tmp_path) == (
        "train_teacher",
        "train_student/seed2",
        "nowhere",
    )


def test_row_records_keep_depth_rows_with_a_value():
    from umdepth.reporting.mapping import TABLES
    from umdepth.reporting.resolve import Cell, ResolvedRow, ResolvedTable
    from umdepth.reporting.seeds import aggregate

    ok = Cell("ok", stats=aggregate([0.25]))
    table = ResolvedTable(
        TABLES["IV"],
        (
            ResolvedRow("measured", "w/o Prompt", "", "synthetic-KITTI", "128x64", "x", (ok, Cell("not run"), ok, ok)),
            ResolvedRow("measured", "not yet", "", "d", None, "x", (Cell("not run"),) * 4),
        ),
        (),
    )
    recs = row_records([table])
    assert recs == [
        {
            "table": "IV",
            "row": "IV: w/o Prompt",
            "dataset": "synthetic-KITTI",
            "resolution": "128x64",
            "abs_rel": 0.25,
            "rmse": 0.25,
            "rmse_log": 0.25,
        }
    ]


def test_a_failing_stage_prints_one_line_and_the_traceback_only_under_umdepth_debug(tmp_path):
    import os
    import subprocess
    import sys

    from tests.repo_copy import REPO

    bad = tmp_path / "params.yaml"
    bad.write_text("training:\n  teacher:\n    train: {epochs: [oops]}\n")
    code = (
        "from umdepth.stages.entry import run_stage\n"
        "from umdepth.config import load_params\n"
        f"run_stage('train_teacher', lambda: load_params({str(bad)!r}))\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "UMDEPTH_DEBUG"}
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, env=env, timeout=120)
    assert proc.returncode == 1
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("train_teacher: error: ") and "Traceback" not in proc.stderr
    assert "epochs" in lines[0] and "UMDEPTH_DEBUG=1" in lines[0]
    debug = subprocess.run(
        [sys.executable, "-c", code],
        cwd=REPO,
        capture_output=True,
        text=True,
        env={**env, "UMDEPTH_DEBUG": "1"},
        timeout=120,
    )
    assert debug.returncode == 1 and "Traceback (most recent call last)" in debug.stderr
