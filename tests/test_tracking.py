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
