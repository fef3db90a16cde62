"""The umdepth command line: subcommands are registered, user errors exit 2 with one clear line."""

from __future__ import annotations

import importlib
import json
import subprocess
import sys

import pytest

from umdepth import cli


def test_every_declared_user_error_exists():
    for module_name, class_name in cli._USER_ERRORS:
        module = importlib.import_module(module_name)
        assert isinstance(getattr(module, class_name), type), f"{module_name}.{class_name}"


def test_all_subcommands_are_registered():
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    assert {"config", "prepare", "evaluate", "predict", "report", "tracking"} <= set(sub.choices)


def test_bad_param_value_exits_2_naming_the_key(tmp_path, capsys):
    params = tmp_path / "params.yaml"
    params.write_text("data:\n  synthetic:\n    kitti_raw:\n      frames_per_drive: ten\n")
    assert cli.main(["config", "show", "--params", str(params)]) == 2
    err = capsys.readouterr().err
    assert 'data.synthetic.kitti_raw.frames_per_drive: expected int, got "ten"' in err
    assert "Traceback" not in err


def test_config_check_reports_every_error_of_the_params_file(tmp_path, capsys):
    params = tmp_path / "params.yaml"
    params.write_text(
        "tracking:\n  experimnt: x\n  probe_timeout_s: 100\n"
        "data:\n  synthetic:\n    kitti_raw:\n      frames_per_drive: ten\n"
    )
    assert cli.main(["config", "check", "--params", str(params)]) == 1
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err.splitlines() == [
        f'{params}: data.synthetic.kitti_raw.frames_per_drive: expected int, got "ten"',
        f"{params}: tracking.experimnt: unknown key (known keys of tracking: enabled, experiment, log_model, "
        "probe_timeout_s, uri)",
        f"{params}: tracking.probe_timeout_s: expected float >= 0.1 and <= 60.0, got 100.0",
        f"{params}: 3 error(s)",
    ]
    params.write_text("tracking:\n  experiment: x\n")
    assert cli.main(["config", "check", "--params", str(params)]) == 0
    assert capsys.readouterr().out == f"{params}: ok (profile embedded)\n"


def test_config_show_prints_one_key_with_its_doc(tmp_path, capsys):
    params = tmp_path / "params.yaml"
    params.write_text("tracking:\n  experiment: mine\n")
    assert cli.main(["config", "show", "tracking.experiment", "--params", str(params)]) == 0
    assert capsys.readouterr().out == "# MLflow experiment name\ntracking.experiment: mine\n"
    assert cli.main(["config", "show", "tracking", "--json", "--params", str(params)]) == 0
    assert json.loads(capsys.readouterr().out)["experiment"] == "mine"
    assert (
        cli.main(
            ["config", "show", "tracking.probe_timeout_s", "-S", "tracking.probe_timeout_s=7", "--params", str(params)]
        )
        == 0
    )
    assert capsys.readouterr().out.splitlines()[-1] == "tracking.probe_timeout_s: 7.0"


def test_config_show_refuses_an_unknown_key_and_lists_that_level(tmp_path, capsys):
    params = tmp_path / "params.yaml"
    params.write_text("profile: embedded\n")
    assert cli.main(["config", "show", "tracking.experimnt", "--params", str(params)]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err.strip() == (
        f"umdepth config: error: {params}: tracking.experimnt: unknown key 'experimnt' "
        "(keys of tracking: enabled, experiment, log_model, probe_timeout_s, uri)"
    )
    assert cli.main(["config", "show", "tracking.experiment.name", "--params", str(params)]) == 2
    assert "tracking.experiment is a value, it has no keys" in capsys.readouterr().err


def test_missing_pose_file_exits_2(tmp_path, capsys):
    code = cli.main(["evaluate", "odometry", "--gt", str(tmp_path / "gt.txt"), "--pred", str(tmp_path / "p.txt")])
    assert code == 2
    assert "gt.txt" in capsys.readouterr().err


def test_internal_errors_are_not_swallowed(monkeypatch):
    def boom(args):
        raise ZeroDivisionError("a bug")

    parser = cli.build_parser()
    monkeypatch.setattr(cli, "build_parser", lambda argv=None: parser)
    args = parser.parse_args(["config", "profiles"])
    monkeypatch.setattr(parser, "parse_args", lambda argv=None: type(args)(**{**vars(args), "func": boom}))
    with pytest.raises(ZeroDivisionError):
        cli.main(["config", "profiles"])


def test_console_script_runs():
    proc = subprocess.run(
        [sys.executable, "-m", "umdepth.cli", "config", "profiles"], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 0 and "embedded" in proc.stdout.split()


def _foreign_python_env() -> dict[str, str]:
    import os

    return {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "UMDEPTH_DEBUG")}


def test_a_stage_started_by_a_python_without_the_packages_names_the_venv():
    # `-S` skips site-packages: the interpreter a shell without the venv on PATH would run for dvc.yaml's `python -m`
    from pathlib import Path

    repo = Path(__file__).resolve().parents[1]
    proc = subprocess.run(
        [sys.executable, "-S", "-m", "pipelines.report"],
        cwd=repo,
        env=_foreign_python_env(),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr and "ModuleNotFoundError" not in proc.stderr
    assert lines[0].startswith(f"pipelines: this Python ({sys.executable}) does not have umdepth's packages (torch")
    assert " not found); " in lines[0]
    assert "source .venv/bin/activate" in lines[0] and "make setup" in lines[0]


def test_the_venv_check_is_silent_when_the_packages_are_there():
    from pathlib import Path

    repo = Path(__file__).resolve().parents[1]
    proc = subprocess.run(
        [sys.executable, "-c", "import pipelines, sys; print(sys.modules.get('torch') is None)"],
        cwd=repo,
        env=_foreign_python_env(),
        capture_output=True,
        text=True,
        timeout=60,
    )
    # the check looks for the packages without importing them (a stage that needs no torch stays fast)
    assert proc.returncode == 0 and proc.stdout.strip() == "True" and proc.stderr == ""


def _evaluated(root, artifact: str, **metrics) -> None:
    import json

    d = root / "evaluate" / artifact
    d.mkdir(parents=True)
    (d / "metrics.json").write_text(
        json.dumps({"profile": "embedded", "dataset": "kitti", "resolution": [640, 192], **metrics})
    )


def test_compare_refuses_an_unknown_metric_and_lists_the_available_ones(tmp_path, capsys):
    _evaluated(tmp_path, "student@seed0", abs_rel=0.12, a1=0.85, uncertainty={"ause_abs_rel": 0.03})
    _evaluated(tmp_path, "teacher", abs_rel=0.15, a1=0.80)
    base = ["compare", "--artifacts", str(tmp_path), "--all", "--params", str(tmp_path / "none.yaml")]
    assert cli.main([*base, "--metric", "abs_rel", "--metric", "nonexistent"]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("umdepth compare: error: unknown metric 'nonexistent'")
    assert "available: a1, abs_rel, uncertainty/ause_abs_rel" in err[0]
    # a metric that only some rows have is no error: the others show "-"
    assert cli.main([*base, "--metric", "uncertainty/ause_abs_rel"]) == 0
    table = capsys.readouterr().out.splitlines()
    assert table[2].split()[-1] == "0.0300" and table[3].split()[-1] == "-"
