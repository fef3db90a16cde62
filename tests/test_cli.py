"""The umdepth command line: subcommands are registered, user errors exit 2 with one clear line."""

from __future__ import annotations

import importlib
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
    assert {"config", "prepare", "evaluate", "predict", "report"} <= set(sub.choices)


def test_bad_param_value_exits_2_naming_the_key(tmp_path, capsys):
    params = tmp_path / "params.yaml"
    params.write_text("data:\n  synthetic:\n    kitti_raw:\n      frames_per_drive: ten\n")
    assert cli.main(["config", "check", "--params", str(params)]) == 2
    err = capsys.readouterr().err
    assert 'data.synthetic.kitti_raw.frames_per_drive: expected int, got "ten"' in err
    assert "Traceback" not in err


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
    proc = subprocess.run([sys.executable, "-m", "umdepth.cli", "config", "profiles"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and "embedded" in proc.stdout.split()
