"""The dvc plots data of the report: one long-format CSV per chart, every run of a family in it."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import pytest
import yaml

from umdepth.reporting.plot_data import PLOT_FILES, curve_rows, run_logs, write_plot_data

REPO = Path(__file__).resolve().parents[1]


def _log(path: Path, records: list[dict]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(json.dumps(r) + "\n" for r in records) + "{cut by a kill\n")


def _rows(path: Path) -> list[dict[str, str]]:
    return list(csv.DictReader(io.StringIO(path.read_text())))


@pytest.fixture
def artifacts(tmp_path: Path) -> Path:
    a = tmp_path / "artifacts"
    _log(a / "train_teacher" / "train_log.jsonl", [{"step": 5, "loss/total": 0.05}, {"step": 10, "loss/total": 0.04}])
    for seed in (0, 1):
        _log(
            a / "train_student" / f"seed{seed}" / "train_log.jsonl",
            [
                {"step": 5, "loss/total": -2.0 - seed, "loss/photometric": 0.12},
                {"step": 5, "val/abs_rel": 0.3},
                {"step": 10, "loss/total": float("nan"), "loss/photometric": 0.11},
            ],
        )
    _log(a / "train_baseline" / "manydepth" / "seed0" / "train_log.jsonl", [{"step": 5, "loss/total": 0.07}])
    _log(a / "train_ablation" / "no_flow" / "seed0" / "train_log.jsonl", [{"step": 5, "loss/photometric": 0.13}])
    _log(a / "train_odometry" / "train_log.jsonl", [{"step": 5, "loss/total": -1.0}])
    return a


def test_each_family_gets_its_runs_and_the_table_iv_chart_the_photometric_term(artifacts, tmp_path):
    counts = write_plot_data(artifacts, tmp_path / "plots")
    assert set(counts) == set(PLOT_FILES)
    teacher = _rows(tmp_path / "plots" / "loss_teacher.csv")
    assert [(r["run"], int(r["step"]), float(r["value"])) for r in teacher] == [
        ("teacher", 5, 0.05),
        ("teacher", 10, 0.04),
    ]
    umdepth = _rows(tmp_path / "plots" / "loss_umdepth.csv")
    # the NaN total of step 10 is left out; the cut last line of each log is skipped
    assert [(r["run"], r["step"], r["value"]) for r in umdepth] == [
        ("student@seed0", "5", "-2.0"),
        ("student@seed1", "5", "-3.0"),
        ("odometry", "5", "-1.0"),
    ]
    assert {r["run"] for r in _rows(tmp_path / "plots" / "loss_manydepth.csv")} == {"manydepth@seed0"}
    table_iv = _rows(tmp_path / "plots" / "loss_table_iv.csv")
    assert {(r["run"], float(r["value"])) for r in table_iv if r["step"] == "5"} == {
        ("student@seed0", 0.12),
        ("student@seed1", 0.12),
        ("ablation_no_flow@seed0", 0.13),
    }
    val = _rows(tmp_path / "plots" / "val_abs_rel.csv")
    assert {(r["run"], float(r["value"])) for r in val} == {("student@seed0", 0.3), ("student@seed1", 0.3)}


def test_a_family_without_runs_gets_a_header_only_file(tmp_path):
    counts = write_plot_data(tmp_path / "empty", tmp_path / "plots")
    assert all(n == 0 for n in counts.values())
    assert (tmp_path / "plots" / "loss_manydepth.csv").read_text() == "run,step,value\n"


def test_a_resumed_run_that_logs_a_step_twice_keeps_the_last_value(tmp_path):
    log = tmp_path / "log.jsonl"
    _log(log, [{"step": 5, "loss/total": 1.0}, {"step": 5, "loss/total": 0.5}, {"step": 6, "loss/total": 0.4}])
    assert curve_rows([("r", log)], "loss/total") == [("r", 5, 0.5), ("r", 6, 0.4)]


def test_run_logs_lists_only_runs_with_a_log(artifacts):
    logs = run_logs(artifacts)
    assert [run for run, _ in logs["umdepth"]] == ["student@seed0", "student@seed1", "odometry"]  # no cityscapes run


def test_dvc_yaml_declares_one_chart_per_plot_file_with_its_axes_and_no_stage_plots():
    dvc = yaml.safe_load((REPO / "dvc.yaml").read_text())
    declared = {}
    for entry in dvc["plots"]:
        ((name, props),) = entry.items()
        declared[name] = props
    for name in PLOT_FILES:
        props = declared[f"reports/plots/{name}"]
        assert props["template"] == "by_run" and props["x"] == "step" and props["y"] == "value", name
        assert props["title"] and props["y_label"]
    assert all(props.get("x") and props.get("y") for props in declared.values())
    assert len(declared) == len(dvc["plots"])  # no chart twice
    for stage, body in dvc["stages"].items():
        assert "plots" not in body and "plots" not in body.get("do", {}), stage
    template = json.loads((REPO / ".dvc" / "plots" / "by_run.json").read_text())
    assert template["encoding"]["color"]["field"] == "run"


def test_the_report_metrics_file_is_the_only_dvc_metric():
    dvc = yaml.safe_load((REPO / "dvc.yaml").read_text())
    metrics = []
    for stage, body in dvc["stages"].items():
        for block in (body, body.get("do", {})):
            metrics += [(stage, m) for m in block.get("metrics", [])]
    assert metrics == [("report", {"reports/metrics.json": {"cache": False, "persist": True}})]
