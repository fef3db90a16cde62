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
