"""The one place that talks to MLflow.

- Default store: ``sqlite:///<repo>/mlflow.db`` with artifacts in ``<repo>/mlartifacts``, where
  ``<repo>`` is the DVC root (:func:`umdepth.paths.repo_root`), so queued DVC experiments, which
  run in temporary copies, still land in the repository's store.
- Artifacts stay in the store's own folder. MLflow stores an experiment's artifact location as an
  absolute path, so a copied or moved checkout would keep writing into the original's folder: when
  the experiment of a sqlite store points outside the folder of that store, runs go to the experiment
  ``<name>@<hash of the folder>`` instead (created with its artifacts beside the store), with a warning.
- ``MLFLOW_TRACKING_URI`` (or ``tracking.uri`` in params) overrides the default.
- The sqlite schema is created once, under a file lock, before any run writes (concurrent first
  writers would otherwise race on MLflow's schema migration).
- A remote (http/https) server is probed with a short timeout; an unreachable one fails at once
  with a clear message instead of MLflow's minutes of retries.
- Telemetry is off.
- MLflow is imported when a run starts (:func:`start_run`), not when this module is: a process that
  only reads params, or runs with ``tracking.enabled: false``, never pays its import. Runs carry
  MLflow's own source tags (``mlflow.source.git.commit``, ``mlflow.source.name``), so the UI's Source
  column shows the commit and the stage entry.
- A run whose process was killed (``kill -9``) cannot end itself: the next start of the same stage
  marks it ``KILLED``.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import subprocess
import urllib.error
import urllib.parse
import urllib.request
import warnings
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping

from umdepth.config.tracking import TrackingConfig
from umdepth.paths import repo_root

__all__ = [
    "TrackingConfig",
    "TrackingError",
    "tracking_uri",
    "init_store",
    "Tracker",
    "start_run",
    "params_hash",
    "git_commit",
    "mlflow_client",
    "checkout_experiment_name",
    "find_experiment",
    "runs_url",
]

# Set before mlflow is imported anywhere in the process.
os.environ.setdefault("MLFLOW_DISABLE_TELEMETRY", "true")
os.environ.setdefault("DO_NOT_TRACK", "true")
os.environ.setdefault("MLFLOW_HTTP_REQUEST_MAX_RETRIES", "0")
os.environ.setdefault("MLFLOW_HTTP_REQUEST_TIMEOUT", "10")
os.environ.setdefault("GIT_PYTHON_REFRESH", "quiet")


class TrackingError(RuntimeError):
    """The tracking store cannot be reached or initialised."""


def tracking_uri(cfg: TrackingConfig | None = None, root: Path | None = None) -> str:
    """The tracking URI in force: ``MLFLOW_TRACKING_URI``, then ``cfg.uri``, then the repo's sqlite."""
    env = os.environ.get("MLFLOW_TRACKING_URI")
    if env:
        return env
    if cfg is not None and cfg.uri:
        return cfg.uri
    return f"sqlite:///{(root or repo_root()) / 'mlflow.db'}"


def _store_dir(uri: str) -> Path | None:
    """The folder of a sqlite store (the checkout, for the default store); None for other stores."""
    return Path(uri[len("sqlite:///") :]).parent if uri.startswith("sqlite:///") else None


def _artifact_root(uri: str) -> str | None:
    folder = _store_dir(uri)
    return (folder.resolve() / "mlartifacts").as_uri() if folder is not None else None


def _probe(uri: str, timeout: float) -> None:
    url = uri.rstrip("/") + "/health"
    try:
        with urllib.request.urlopen(url, timeout=timeout) as resp:  # noqa: S310 - user-given tracking server
            if resp.status >= 500:
                raise TrackingError(f"MLflow tracking server {uri} answered HTTP {resp.status} on /health")
    except urllib.error.HTTPError as exc:
        if exc.code >= 500:
            raise TrackingError(f"MLflow tracking server {uri} answered HTTP {exc.code} on /health") from exc
    except (urllib.error.URLError, OSError, TimeoutError) as exc:
        raise TrackingError(
            f"MLflow tracking server {uri} is unreachable ({getattr(exc, 'reason', exc)}); "
            "unset MLFLOW_TRACKING_URI / tracking.uri to use the repository's sqlite store, "
            "or set tracking.enabled: false"
        ) from exc


def init_store(uri: str, *, timeout: float = 3.0) -> None:
    """Make the store usable: create the sqlite schema once (locked), or probe a remote server."""
    if uri.startswith(("http://", "https://")):
        _probe(uri, timeout)
        return
    if not uri.startswith("sqlite:///"):
        return  # file stores and others need no preparation
    db = Path(uri[len("sqlite:///") :])
    db.parent.mkdir(parents=True, exist_ok=True)
    lock_path = db.with_name(db.name + ".lock")
    with open(lock_path, "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # one process migrates; the others wait, then find it ready
        try:
            from mlflow.store.tracking.sqlalchemy_store import SqlAlchemyStore

            art = _artifact_root(uri)
            SqlAlchemyStore(uri, art).engine.dispose()
        except Exception as exc:  # sqlalchemy/alembic raise many types
            raise TrackingError(f"cannot initialise the MLflow store {uri}: {exc}") from exc
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def params_hash(params: Mapping[str, Any]) -> str:
    """Stable short hash of a (nested) params mapping."""
    blob = json.dumps(params, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


#: Files DVC itself rewrites during `dvc repro` (the lock after each stage, the .gitignore entries of
#: new outputs): a change to them alone does not make the tree "dirty", or every stage after the first
#: would record the commit of a clean checkout as modified.
_DVC_WRITTEN = (":(exclude)dvc.lock", ":(exclude,glob)**/.gitignore", ":(exclude).gitignore")


def git_commit(root: Path | None = None) -> str:
    """HEAD commit of the repository (``unknown`` outside git), with ``-dirty`` when a tracked file is modified.

    Changes DVC makes while it reproduces the graph (``dvc.lock``, ``.gitignore`` files) do not count.
    """
    cwd = str(root or repo_root())
    try:
        sha = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=cwd, capture_output=True, text=True, timeout=10, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no", "--", ".", *_DVC_WRITTEN],
            cwd=cwd,
            capture_output=True,
            text=True,
            timeout=10,
        ).stdout.strip()
        return sha + ("-dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def _flatten(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


_READ_ONLY_HINT = (
    " — the MLflow store is read-only for this user: make it (and its folder) writable, point "
    "MLFLOW_TRACKING_URI or tracking.uri at a writable store, or set tracking.enabled: false"
)


@contextlib.contextmanager
def _mlflow_errors(what: str) -> Iterator[None]:
    """MLflow, SQLAlchemy and the file system raise many types: each becomes a :class:`TrackingError` naming
    the call."""
    try:
        yield
    except TrackingError:
        raise
    except Exception as exc:  # noqa: BLE001
        message = f"MLflow {what} failed: {type(exc).__name__}: {exc}"
        if "readonly" in message.replace("-", "").replace(" ", "").lower():
            message += _READ_ONLY_HINT
        raise TrackingError(message) from exc


def mlflow_client(cfg: TrackingConfig | None = None) -> Any:
    """An ``MlflowClient`` of the store in force (schema created first): for readers such as ``umdepth compare``."""
    uri = tracking_uri(cfg)
    init_store(uri, timeout=cfg.probe_timeout_s if cfg is not None else 3.0)
    with _mlflow_errors("client"):
        from mlflow.tracking import MlflowClient

        return MlflowClient(tracking_uri=uri)


def _local_path(location: str) -> Path | None:
    """The folder of a ``file:`` (or plain path) artifact location; None for remote ones (s3:, mlflow-artifacts:)."""
    parsed = urllib.parse.urlparse(location)
    if parsed.scheme == "file":
        return Path(urllib.request.url2pathname(parsed.path))
    if parsed.scheme == "":
        return Path(location)
    return None


def _outside(location: str, folder: Path) -> bool:
    path = _local_path(location)
    return path is not None and not path.resolve().is_relative_to(folder.resolve())


def checkout_experiment_name(name: str, folder: Path) -> str:
    """``<name>@<8 hex digits of the folder's path>``: the experiment of a copied or moved store's folder."""
    return f"{name}@{hashlib.sha256(str(folder.resolve()).encode()).hexdigest()[:8]}"


_WARNED: set[tuple[str, str]] = set()


def find_experiment(client: Any, name: str, uri: str, *, create: bool = False) -> tuple[str | None, str]:
    """``(experiment id, name)`` of the experiment runs of ``name`` go to in the store ``uri``.

    That is ``name`` itself, unless the store is a sqlite file whose experiment ``name`` keeps its artifacts
    outside the store's folder (the folder was copied or moved: writing there would change the original
    checkout); then it is :func:`checkout_experiment_name`, with its artifacts in ``<folder>/mlartifacts``.
    The id is None when that experiment does not exist and ``create`` is false.
    """
    folder = _store_dir(uri)
    exp = client.get_experiment_by_name(name)
    if folder is not None and exp is not None and _outside(exp.artifact_location, folder):
        own = checkout_experiment_name(name, folder)
        if (uri, name) not in _WARNED:
            _WARNED.add((uri, name))
            warnings.warn(
                f"MLflow experiment {name!r} of {uri} keeps its artifacts in {exp.artifact_location}, outside "
                f"{folder.resolve()} (the store was copied or moved): this checkout logs to experiment {own!r}, "
                f"with its artifacts in {folder.resolve() / 'mlartifacts'}",
                UserWarning,
                stacklevel=3,
            )
        name, exp = own, client.get_experiment_by_name(own)
    if exp is not None:
        return exp.experiment_id, name
    if not create:
        return None, name
    root = _artifact_root(uri)
    try:
        return client.create_experiment(name, artifact_location=root and f"{root}/{name}"), name
    except Exception:  # another process created it between the two calls
        exp = client.get_experiment_by_name(name)
        if exp is None:
            raise
        return exp.experiment_id, name


def runs_url(cfg: TrackingConfig, *, host: str = "127.0.0.1", port: int = 5000) -> str:
    """The link to the runs table of the configured experiment in the MLflow UI.

    ``http://<host>:<port>/#/experiments/<id>/runs`` for a local store browsed with ``mlflow ui`` (MLflow 3
    opens an experiment without ``/runs`` on its GenAI page); a tracking server's own address otherwise.

    Raises:
        TrackingError: the store or the experiment does not exist yet (no stage has logged a run).
    """
    uri = tracking_uri(cfg)
    folder = _store_dir(uri)
    if folder is not None and not Path(uri[len("sqlite:///") :]).is_file():
        raise TrackingError(f"no MLflow store at {uri} yet: run a stage first (e.g. `dvc repro`)")
    client = mlflow_client(cfg)
    with _mlflow_errors("experiment lookup"):
        exp_id, name = find_experiment(client, cfg.experiment, uri)
    if exp_id is None:
        raise TrackingError(f"no MLflow experiment {name!r} in {uri} yet: run a stage first (e.g. `dvc repro`)")
    base = uri.rstrip("/") if uri.startswith(("http://", "https://")) else f"http://{host}:{port}"
    return f"{base}/#/experiments/{exp_id}/runs"


def _process_alive(host: str | None, pid: str | None) -> bool:
    """Whether the process that opened a run may still be running (unknown hosts count as alive)."""
    import socket

    if host != socket.gethostname() or not pid or not pid.isdigit():
        return host != socket.gethostname() and bool(host)
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _close_killed(client: Any, experiment_id: str, stage: str) -> list[str]:
    """Mark KILLED the RUNNING runs of ``stage`` whose process is gone (a stage killed with -9 never ended its run)."""
    stage_tag = stage.replace("'", "")
    runs = client.search_runs(
        [experiment_id],
        filter_string=f"tags.`umdepth.stage` = '{stage_tag}' and attributes.status = 'RUNNING'",
        max_results=100,
    )
    killed = []
    for r in runs:
        tags = r.data.tags
        if not _process_alive(tags.get("umdepth.host"), tags.get("umdepth.pid")):
            client.set_terminated(r.info.run_id, status="KILLED")
            killed.append(r.info.run_id)
    return killed


class Tracker:
    """Logging handle of one run; every method is a no-op when tracking is disabled."""

    def __init__(self, client: Any | None, run_id: str | None, *, log_model: bool = True):
        self._client = client
        self.run_id = run_id
        self._log_model = log_model

    @property
    def active(self) -> bool:
        return self._client is not None

    def log_params(self, params: Mapping[str, Any]) -> None:
        if not self.active:
            return
        from mlflow.entities import Param

        flat = _flatten(params)
        items = [Param(k[:250], str(v)[:6000]) for k, v in sorted(flat.items())]
        for i in range(0, len(items), 100):  # MLflow's batch limit
            with _mlflow_errors("log_batch"):
                self._client.log_batch(self.run_id, params=items[i : i + 100])

    def log_metrics(self, metrics: Mapping[str, float], step: int | None = None) -> None:
        if not self.active:
            return
        import time

        from mlflow.entities import Metric

        ts = int(time.time() * 1000)
        items = [Metric(k, float(v), ts, int(step or 0)) for k, v in metrics.items() if v is not None]
        for i in range(0, len(items), 1000):
            with _mlflow_errors("log_batch"):
                self._client.log_batch(self.run_id, metrics=items[i : i + 1000])

    def set_tags(self, tags: Mapping[str, Any]) -> None:
        if not self.active:
            return
        from mlflow.entities import RunTag

        with _mlflow_errors("log_batch"):
            self._client.log_batch(self.run_id, tags=[RunTag(k, str(v)) for k, v in tags.items()])

    def log_artifact(self, path: str | os.PathLike[str], artifact_path: str | None = None) -> None:
        if self.active:
            with _mlflow_errors("log_artifact"):
                self._client.log_artifact(self.run_id, str(Path(path).resolve()), artifact_path)

    def log_files(self, files: Iterable[str | os.PathLike[str]], root: str | os.PathLike[str]) -> None:
        """Log each file under its folder relative to ``root`` (``reports/figures/a.png`` -> ``figures/a.png``)."""
        base = Path(root).resolve()
        for file in files:
            parent = Path(file).resolve().parent.relative_to(base).as_posix()
            self.log_artifact(file, None if parent == "." else parent)

    def log_model(self, weights: str | os.PathLike[str]) -> None:
        """Log a run's final weights and their ``.json`` provenance sidecar under ``weights/``.

        A no-op unless ``tracking.log_model`` (the default) is true.
        """
        if not (self.active and self._log_model):
            return
        sidecar = Path(weights).with_suffix(".json")
        for file in (Path(weights), *((sidecar,) if sidecar.is_file() else ())):
            self.log_artifact(file, "weights")


def _source_name() -> str:
    """The stage entry that runs (``pipelines/train_teacher.py``), else the program."""
    import sys

    main = sys.modules.get("__main__")
    file = getattr(main, "__file__", None) or (sys.argv[0] if sys.argv else "")
    try:
        return Path(file).resolve().relative_to(repo_root().resolve()).as_posix()
    except ValueError:
        return Path(file).name or "python"


@contextlib.contextmanager
def start_run(
    cfg: TrackingConfig,
    *,
    stage: str,
    params: Mapping[str, Any] | None = None,
    tags: Mapping[str, Any] | None = None,
    run_name: str | None = None,
) -> Iterator[Tracker]:
    """Open an MLflow run for ``stage`` (tags: stage, git commit, params hash, DVC experiment name).

    The run ends FINISHED on success and FAILED on an exception (which propagates); a run of the same
    stage left RUNNING by a killed process is marked KILLED first. Failures of MLflow calls raise
    :class:`TrackingError` naming the call.
    """
    if not cfg.enabled:
        yield Tracker(None, None)
        return
    import socket

    client = mlflow_client(cfg)
    uri = tracking_uri(cfg)
    with _mlflow_errors("experiment lookup"):
        exp_id, _ = find_experiment(client, cfg.experiment, uri, create=True)
    with _mlflow_errors("search_runs"):
        killed = _close_killed(client, exp_id, stage)
    if killed:
        print(
            f"{stage}: MLflow run(s) {', '.join(killed)} of this stage were left RUNNING by a killed process: "
            "marked KILLED",
            flush=True,
        )
    commit = git_commit()
    all_tags = {
        "umdepth.host": socket.gethostname(),
        "umdepth.pid": str(os.getpid()),
        "umdepth.stage": stage,
        "umdepth.git_commit": commit,
        "umdepth.params_hash": params_hash(dict(params or {})),
        "mlflow.source.type": "LOCAL",
        "mlflow.source.name": _source_name(),
    }
    if commit != "unknown":
        all_tags["mlflow.source.git.commit"] = commit.removesuffix("-dirty")
    if os.environ.get("DVC_EXP_NAME"):
        all_tags["dvc.exp_name"] = os.environ["DVC_EXP_NAME"]
    all_tags.update({k: str(v) for k, v in (tags or {}).items()})
    with _mlflow_errors("create_run"):
        run_id = client.create_run(exp_id, run_name=run_name or stage, tags=all_tags).info.run_id
    tracker = Tracker(client, run_id, log_model=cfg.log_model)
    status = "FAILED"
    try:
        if params:
            tracker.log_params(params)
        yield tracker
        status = "FINISHED"
    finally:
        with _mlflow_errors("set_terminated"):
            client.set_terminated(run_id, status=status)
