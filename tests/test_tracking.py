"""MLflow store resolution, one-time initialisation, fast failure and run logging."""

from __future__ import annotations

import multiprocessing as mp
import socket
import time
from pathlib import Path

import pytest

from umdepth.paths import repo_root
from umdepth.tracking import TrackingConfig, TrackingError, init_store, start_run, tracking_uri


@pytest.fixture()
def fake_repo(tmp_path, monkeypatch):
    (tmp_path / ".dvc").mkdir()
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    monkeypatch.delenv("DVC_ROOT", raising=False)
    monkeypatch.delenv("UMDEPTH_REPO_ROOT", raising=False)
    return tmp_path


def test_default_uri_is_repo_sqlite_not_cwd(fake_repo, monkeypatch):
    sub = fake_repo / "pipelines" / "deep"
    sub.mkdir(parents=True)
    monkeypatch.chdir(sub)
    assert tracking_uri(TrackingConfig()) == f"sqlite:///{fake_repo.resolve()}/mlflow.db"


def test_dvc_temp_copy_resolves_to_parent_repo(fake_repo, monkeypatch):
    copy = fake_repo / ".dvc" / "tmp" / "exps" / "tmpabc123"
    (copy / ".dvc").mkdir(parents=True)
    monkeypatch.chdir(copy)
    assert repo_root() == fake_repo.resolve()
    monkeypatch.setenv("DVC_ROOT", str(copy))
    assert repo_root() == fake_repo.resolve()


def test_env_and_config_override(fake_repo, monkeypatch):
    monkeypatch.chdir(fake_repo)
    assert tracking_uri(TrackingConfig(uri="sqlite:////x/y.db")) == "sqlite:////x/y.db"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", "http://127.0.0.1:1")
    assert tracking_uri(TrackingConfig(uri="sqlite:////x/y.db")) == "http://127.0.0.1:1"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_unreachable_server_fails_fast_with_clear_message():
    uri = f"http://127.0.0.1:{_free_port()}"
    t0 = time.perf_counter()
    with pytest.raises(TrackingError, match="unreachable"):
        init_store(uri, timeout=1.0)
    assert time.perf_counter() - t0 < 5.0


def _init(uri: str) -> None:
    init_store(uri)


def test_store_initialised_once_under_concurrency(tmp_path):
    uri = f"sqlite:///{tmp_path}/mlflow.db"
    ctx = mp.get_context("spawn")
    procs = [ctx.Process(target=_init, args=(uri,)) for _ in range(2)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(120)
    assert [p.exitcode for p in procs] == [0, 0]
    assert (tmp_path / "mlflow.db").stat().st_size > 0
    init_store(uri)  # idempotent


def test_run_logs_params_metrics_tags_and_status(fake_repo, monkeypatch):
    monkeypatch.chdir(fake_repo)
    cfg = TrackingConfig(experiment="unit")
    with start_run(cfg, stage="train_teacher", params={"a": {"b": 1}}) as run:
        run.log_metrics({"loss/photometric": 0.5}, step=3)
        run_id = run.run_id
    with pytest.raises(ValueError):
        with start_run(cfg, stage="broken") as failed:
            failed_id = failed.run_id
            raise ValueError("boom")
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=tracking_uri(cfg))
    run = client.get_run(run_id)
    assert run.data.params == {"a.b": "1"}
    assert run.data.metrics == {"loss/photometric": 0.5}
    assert run.data.tags["umdepth.stage"] == "train_teacher"
    assert len(run.data.tags["umdepth.params_hash"]) == 16
    assert run.info.status == "FINISHED"
    assert client.get_run(failed_id).info.status == "FAILED"
    assert Path(fake_repo / "mlflow.db").is_file()


def test_disabled_tracking_writes_nothing(fake_repo, monkeypatch):
    monkeypatch.chdir(fake_repo)
    with start_run(TrackingConfig(enabled=False), stage="x") as run:
        run.log_metrics({"a": 1.0})
        assert not run.active
    assert not (fake_repo / "mlflow.db").exists()


def test_runs_log_artifacts_and_mlflow_source_tags(fake_repo, monkeypatch):
    monkeypatch.chdir(fake_repo)
    cfg = TrackingConfig(experiment="warm")
    (fake_repo / "note.txt").write_text("hi")
    with start_run(cfg, stage="b", params={"p": 2}) as run:
        run.log_artifact("note.txt")
        run.set_tags({"x": 1})
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=tracking_uri(cfg))
    got = client.get_run(run.run_id)
    assert got.data.params == {"p": "2"} and got.data.tags["x"] == "1"
    assert [a.path for a in client.list_artifacts(run.run_id)] == ["note.txt"]
    assert got.data.tags["mlflow.source.type"] == "LOCAL" and got.data.tags["mlflow.source.name"]
    commit = got.data.tags["umdepth.git_commit"]
    if commit != "unknown":
        assert got.data.tags["mlflow.source.git.commit"] == commit.removesuffix("-dirty")


def test_store_error_raises_tracking_error_naming_the_store(tmp_path):
    (tmp_path / "file").write_text("not a folder")
    cfg = TrackingConfig(uri=f"sqlite:///{tmp_path}/file/mlflow.db")
    with pytest.raises((TrackingError, OSError), match="file"):
        with start_run(cfg, stage="x"):
            pass


def test_read_only_store_error_says_how_to_fix_it(tmp_path):
    import os

    if os.geteuid() == 0:
        pytest.skip("root writes read-only files")
    uri = f"sqlite:///{tmp_path}/mlflow.db"
    with start_run(TrackingConfig(uri=uri), stage="first"):
        pass
    (tmp_path / "mlflow.db").chmod(0o444)
    tmp_path.chmod(0o555)
    try:
        with pytest.raises(TrackingError, match="read-only for this user"):
            with start_run(TrackingConfig(uri=uri), stage="second"):
                pass
    finally:
        tmp_path.chmod(0o755)


def test_reading_params_never_imports_mlflow(tmp_path):
    import subprocess
    import sys

    code = (
        "import sys\nfrom umdepth.tracking import TrackingConfig, start_run\n"
        "with start_run(TrackingConfig(enabled=False), stage='s', params={'a': 1}) as run:\n"
        "    run.log_metrics({'m': 1.0})\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('mlflow', 'sqlalchemy', 'alembic', 'torch')))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=repo_root(), capture_output=True, text=True, timeout=120, check=True
    ).stdout
    assert out.strip() == "[]"


def test_no_tracking_process_outlives_its_run(tmp_path):
    import subprocess
    import sys

    code = (
        "import os\nfrom umdepth.tracking import TrackingConfig, start_run\n"
        f"with start_run(TrackingConfig(uri='sqlite:///{tmp_path}/mlflow.db'), stage='s') as run:\n"
        "    run.log_metrics({'m': 1.0})\n"
        "print(os.getpid())\n"
    )
    pid = subprocess.run(
        [sys.executable, "-c", code], cwd=repo_root(), capture_output=True, text=True, timeout=120, check=True
    ).stdout.strip()
    children = subprocess.run(["ps", "-o", "pid=", "--ppid", pid], capture_output=True, text=True).stdout.split()
    assert children == []


def test_git_commit_ignores_the_files_dvc_rewrites_during_a_repro(tmp_path):
    import subprocess

    from umdepth.tracking import git_commit

    def git(*args):
        subprocess.run(
            ["git", "-c", "user.email=t@t", "-c", "user.name=t", *args], cwd=tmp_path, check=True, capture_output=True
        )

    (tmp_path / "code.py").write_text("a = 1\n")
    (tmp_path / "dvc.lock").write_text("schema: '2.0'\n")
    (tmp_path / "reports").mkdir()
    (tmp_path / "reports" / ".gitignore").write_text("/tables.md\n")
    git("init", "-q")
    git("add", ".")
    git("commit", "-qm", "init")
    clean = git_commit(tmp_path)
    assert len(clean) == 40 and not clean.endswith("-dirty")
    (tmp_path / "dvc.lock").write_text("schema: '2.0'\nstages: {}\n")  # DVC after a stage
    (tmp_path / "reports" / ".gitignore").write_text("/tables.md\n/figures\n")
    assert git_commit(tmp_path) == clean
    (tmp_path / "code.py").write_text("a = 2\n")  # the user's change
    assert git_commit(tmp_path) == clean + "-dirty"


def test_a_run_left_running_by_a_killed_stage_is_marked_killed_at_the_next_start(tmp_path):
    import os
    import signal
    import subprocess
    import sys

    uri = f"sqlite:///{tmp_path}/mlflow.db"
    code = (
        "import sys, time\nfrom umdepth.tracking import TrackingConfig, start_run\n"
        f"with start_run(TrackingConfig(uri='{uri}'), stage='train_teacher') as run:\n"
        "    print(run.run_id, flush=True)\n    time.sleep(300)\n"
    )
    env = dict(os.environ)
    proc = subprocess.Popen([sys.executable, "-c", code], cwd=repo_root(), stdout=subprocess.PIPE, text=True, env=env)
    try:
        killed_id = proc.stdout.readline().strip()
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=uri)
    assert client.get_run(killed_id).info.status == "RUNNING"
    with start_run(TrackingConfig(uri=uri), stage="train_other") as other:
        pass
    assert client.get_run(killed_id).info.status == "RUNNING"  # another stage's start leaves it alone
    with start_run(TrackingConfig(uri=uri), stage="train_teacher") as again:
        assert again.run_id != killed_id
    assert client.get_run(killed_id).info.status == "KILLED"
    assert client.get_run(other.run_id).info.status == "FINISHED"


def _files(folder: Path) -> dict[str, tuple[int, int]]:
    return {
        str(p.relative_to(folder)): (p.stat().st_size, p.stat().st_mtime_ns) for p in folder.rglob("*") if p.is_file()
    }


def test_a_copied_checkout_writes_no_artifact_into_the_original(tmp_path, monkeypatch):
    import shutil

    from mlflow.tracking import MlflowClient

    from umdepth.tracking import checkout_experiment_name

    for var in ("MLFLOW_TRACKING_URI", "DVC_ROOT", "UMDEPTH_REPO_ROOT"):
        monkeypatch.delenv(var, raising=False)
    original = tmp_path / "original"
    (original / ".dvc").mkdir(parents=True)
    (original / "note.txt").write_text("first")
    monkeypatch.chdir(original)
    cfg = TrackingConfig(experiment="moved")
    with start_run(cfg, stage="s") as run:
        run.log_artifact("note.txt")
    client = MlflowClient(tracking_uri=tracking_uri(cfg))
    exp = client.get_experiment_by_name("moved")
    assert exp.artifact_location == (original.resolve() / "mlartifacts" / "moved").as_uri()
    assert (original / "mlartifacts" / "moved" / run.run_id / "artifacts" / "note.txt").read_text() == "first"

    copy = Path(shutil.copytree(original, tmp_path / "copy"))
    before = _files(original)
    monkeypatch.chdir(copy)
    (copy / "note.txt").write_text("second")
    with pytest.warns(UserWarning, match="outside .*copy.* logs to experiment 'moved@"):
        with start_run(cfg, stage="s") as moved:
            moved.log_artifact("note.txt")
    with start_run(cfg, stage="s") as again:  # the same experiment of the copy, no second warning
        again.log_artifact("note.txt")
    assert _files(original) == before

    client = MlflowClient(tracking_uri=tracking_uri(cfg))
    own = client.get_experiment_by_name(checkout_experiment_name("moved", copy))
    assert own.name.startswith("moved@") and len(own.name) == len("moved@") + 8
    assert own.artifact_location == f"{(copy.resolve() / 'mlartifacts').as_uri()}/{own.name}"
    for run_id in (moved.run_id, again.run_id):
        assert client.get_run(run_id).info.experiment_id == own.experiment_id
        assert (copy / "mlartifacts" / own.name / run_id / "artifacts" / "note.txt").read_text() == "second"

    from umdepth.stages.compare import rows_from_mlflow

    with start_run(cfg, stage="evaluate@teacher", tags={"umdepth.profile": "embedded"}) as evaluated:
        evaluated.log_metrics({"abs_rel": 0.25})
    assert [(r.model, r.metrics) for r in rows_from_mlflow(cfg)] == [("teacher", {"abs_rel": 0.25})]
    assert _files(original) == before


def test_source_tags_name_the_stage_entry_and_the_commit(tmp_path):
    import os
    import subprocess
    import sys

    (tmp_path / ".dvc").mkdir()
    (tmp_path / "pipelines").mkdir()
    (tmp_path / "pipelines" / "__init__.py").write_text("")
    (tmp_path / "pipelines" / "train_teacher.py").write_text(
        "from umdepth.tracking import TrackingConfig, start_run\n"
        "with start_run(TrackingConfig(experiment='src'), stage='train_teacher') as run:\n"
        "    print(run.run_id)\n"
    )
    git = ["git", "-c", "user.email=t@t", "-c", "user.name=t"]
    subprocess.run([*git, "init", "-q"], cwd=tmp_path, check=True)
    subprocess.run([*git, "add", "pipelines"], cwd=tmp_path, check=True)
    subprocess.run([*git, "commit", "-qm", "entry"], cwd=tmp_path, check=True)
    head = subprocess.run(
        ["git", "rev-parse", "HEAD"], cwd=tmp_path, capture_output=True, text=True, check=True
    ).stdout.strip()
    env = {k: v for k, v in os.environ.items() if k not in ("MLFLOW_TRACKING_URI", "DVC_ROOT", "UMDEPTH_REPO_ROOT")}
    run_id = subprocess.run(
        [sys.executable, "-m", "pipelines.train_teacher"],  # as dvc.yaml runs a stage
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    ).stdout.strip()
    from mlflow.tracking import MlflowClient

    tags = MlflowClient(tracking_uri=f"sqlite:///{tmp_path}/mlflow.db").get_run(run_id).data.tags
    assert tags["mlflow.source.name"] == "pipelines/train_teacher.py"
    assert tags["mlflow.source.type"] == "LOCAL"
    assert tags["mlflow.source.git.commit"] == head and len(head) == 40


def _artifacts(client, run_id: str, path: str | None = None) -> list[str]:
    out = []
    for item in client.list_artifacts(run_id, path):
        out += _artifacts(client, run_id, item.path) if item.is_dir else [item.path]
    return sorted(out)


def test_training_stages_log_their_weights_unless_switched_off(tmp_path, monkeypatch):
    import dataclasses
    import json

    from mlflow.tracking import MlflowClient

    import umdepth.training
    import umdepth.training.determinism
    from umdepth.config import Params
    from umdepth.stages.runs import RunRef
    from umdepth.stages.train import _fit
    from umdepth.training.loop import TrainResult

    def fake_train(system, step_fn, items, cfg, out, **kwargs):
        out = Path(out)
        (out / "checkpoints").mkdir(parents=True, exist_ok=True)
        (out / "checkpoints" / "train_log.jsonl").write_text('{"step": 1, "loss/total": 1.0}\n')
        (out / "model.pt").write_bytes(b"weights")
        (out / "model.json").write_text('{"stage": "t"}')
        (out / "metrics.json").write_text(json.dumps({"abs_rel": 0.2}))
        return TrainResult(1, None, {}, {}, out / "checkpoints", out / "model.pt", out / "metrics.json", "h")

    monkeypatch.setattr(umdepth.training, "train", fake_train)
    monkeypatch.setattr(umdepth.training.determinism, "configure", lambda **kwargs: None)
    uri = f"sqlite:///{tmp_path}/mlflow.db"
    client = MlflowClient(tracking_uri=uri)
    logged = {}
    for switch in (True, False):
        params = dataclasses.replace(Params(), tracking=TrackingConfig(uri=uri, experiment="w", log_model=switch))
        run = RunRef(f"train_{switch}", tmp_path / f"run_{switch}")
        _fit(params, run, None, None, [], params.training.teacher.train, {"a": 1}, validate=None, tags={}, data={})
        (found,) = client.search_runs(
            [client.get_experiment_by_name("w").experiment_id], f"tags.`umdepth.stage` = '{run.stage}'"
        )
        logged[switch] = _artifacts(client, found.info.run_id)
    assert logged[True] == ["train_log.jsonl", "weights/model.json", "weights/model.pt"]
    assert logged[False] == ["train_log.jsonl"]


def test_the_report_stage_logs_its_tables_and_figures(tmp_path, monkeypatch):
    import dataclasses

    from mlflow.tracking import MlflowClient

    import umdepth.reporting.build
    from umdepth.config import Params
    from umdepth.reporting.build import ReportResult
    from umdepth.stages.report import run_report

    def fake_build(mapping, artifacts, out):
        files = [out / "figures" / "bars.png", out / "tables.md", out / "tables.csv", out / "plots" / "rows.json"]
        for f in files:
            f.parent.mkdir(parents=True, exist_ok=True)
            f.write_text(f.name)
        (out / "stale.txt").write_text("not part of this build")
        return ReportResult(out, tuple(files), (), ())

    monkeypatch.setattr(umdepth.reporting.build, "build_report", fake_build)
    uri = f"sqlite:///{tmp_path}/mlflow.db"
    params = dataclasses.replace(Params(), tracking=TrackingConfig(uri=uri, experiment="r"))
    run_report(params, artifacts=tmp_path / "artifacts", out=tmp_path / "reports")
    client = MlflowClient(tracking_uri=uri)
    (run,) = client.search_runs([client.get_experiment_by_name("r").experiment_id])
    assert _artifacts(client, run.info.run_id) == ["figures/bars.png", "plots/rows.json", "tables.csv", "tables.md"]
    local = client.download_artifacts(run.info.run_id, "figures/bars.png", str(tmp_path / "dl"))
    assert Path(local).read_text() == "bars.png"


def test_runs_url_opens_the_runs_table_of_the_experiment(tmp_path, monkeypatch, capsys):
    from umdepth import cli
    from umdepth.tracking import runs_url

    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    cfg = TrackingConfig(uri=f"sqlite:///{tmp_path}/mlflow.db", experiment="ui")
    with pytest.raises(TrackingError, match="no MLflow store at .*mlflow.db yet"):
        runs_url(cfg)
    assert not (tmp_path / "mlflow.db").exists()
    with start_run(TrackingConfig(uri=cfg.uri, experiment="other"), stage="s"):
        pass
    with pytest.raises(TrackingError, match="no MLflow experiment 'ui'"):
        runs_url(cfg)
    with start_run(cfg, stage="s") as run:
        pass
    from mlflow.tracking import MlflowClient

    exp_id = MlflowClient(tracking_uri=cfg.uri).get_run(run.run_id).info.experiment_id
    assert exp_id not in ("", "0")
    assert runs_url(cfg) == f"http://127.0.0.1:5000/#/experiments/{exp_id}/runs"
    assert runs_url(cfg, port=8080) == f"http://127.0.0.1:8080/#/experiments/{exp_id}/runs"
    params = tmp_path / "params.yaml"
    params.write_text(f"tracking: {{uri: 'sqlite:///{tmp_path}/mlflow.db', experiment: ui}}\n")
    assert cli.main(["tracking", "url", "--params", str(params)]) == 0
    assert capsys.readouterr().out == f"http://127.0.0.1:5000/#/experiments/{exp_id}/runs\n"
