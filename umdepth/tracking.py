"""The one place that talks to MLflow.

- Default store: ``sqlite:///<repo>/mlflow.db`` with artifacts in ``<repo>/mlartifacts``, where
  ``<repo>`` is the DVC root (:func:`umdepth.paths.repo_root`), so queued DVC experiments, which
  run in temporary copies, still land in the repository's store.
- ``MLFLOW_TRACKING_URI`` (or ``tracking.uri`` in params) overrides the default.
- The sqlite schema is created once, under a file lock, before any run writes (concurrent first
  writers would otherwise race on MLflow's schema migration).
- A remote (http/https) server is probed with a short timeout; an unreachable one fails at once
  with a clear message instead of MLflow's minutes of retries.
- Telemetry is off.
- MLflow itself runs in a separate server process, never in the caller: importing ``mlflow`` + its
  SQLAlchemy store costs ~3 s of CPU per process (measured: the import, not the schema check, which
  takes ~50 ms on an existing store). One per-user daemon (see :func:`prewarm`) serves every process
  and imports MLflow once; each tracker call is a synchronous request to it, so errors surface where
  they did in-process (as :class:`TrackingError`). ``UMDEPTH_TRACKING_DAEMON=0`` uses a private
  worker process per caller instead.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import subprocess
import sys
import threading
import urllib.error
import urllib.request
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator, Mapping

from umdepth.paths import repo_root
from umdepth.schema import spec

__all__ = ["TrackingConfig", "TrackingError", "tracking_uri", "init_store", "prewarm", "Tracker", "start_run", "params_hash", "git_commit"]

# Set before mlflow is imported anywhere in the process.
os.environ.setdefault("MLFLOW_DISABLE_TELEMETRY", "true")
os.environ.setdefault("DO_NOT_TRACK", "true")
os.environ.setdefault("MLFLOW_HTTP_REQUEST_MAX_RETRIES", "0")
os.environ.setdefault("MLFLOW_HTTP_REQUEST_TIMEOUT", "10")
os.environ.setdefault("GIT_PYTHON_REFRESH", "quiet")


class TrackingError(RuntimeError):
    """The tracking store cannot be reached or initialised."""


@dataclass(frozen=True)
class TrackingConfig:
    enabled: bool = spec(True, doc="log runs to MLflow")
    experiment: str = spec("umdepth", doc="MLflow experiment name")
    uri: str | None = spec(None, doc="tracking URI; null = sqlite:///<repo>/mlflow.db (MLFLOW_TRACKING_URI wins)")
    probe_timeout_s: float = spec(3.0, min=0.1, max=60.0, doc="timeout of the reachability probe of a remote server")


def tracking_uri(cfg: TrackingConfig | None = None, root: Path | None = None) -> str:
    """The tracking URI in force: ``MLFLOW_TRACKING_URI``, then ``cfg.uri``, then the repo's sqlite."""
    env = os.environ.get("MLFLOW_TRACKING_URI")
    if env:
        return env
    if cfg is not None and cfg.uri:
        return cfg.uri
    return f"sqlite:///{(root or repo_root()) / 'mlflow.db'}"


def _artifact_root(uri: str) -> str | None:
    if uri.startswith("sqlite:///"):
        return (Path(uri[len("sqlite:///"):]).parent / "mlartifacts").as_uri()
    return None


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
    db = Path(uri[len("sqlite:///"):])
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
        sha = subprocess.run(["git", "rev-parse", "HEAD"], cwd=cwd, capture_output=True, text=True, timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", ".", *_DVC_WRITTEN], cwd=cwd,
                               capture_output=True, text=True, timeout=10).stdout.strip()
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


class _Channel:
    """A connection to an MLflow server process; requests and replies are JSON lines.

    The server is the per-user daemon (a Unix socket) or, where that cannot be used, a private child
    process (its stdin and a duplicate of its stdout; the child points fd 1 at stderr, so anything MLflow
    prints cannot corrupt a reply).
    """

    def __init__(self, rfile: Any, wfile: Any, what: str, *, proc: subprocess.Popen | None = None, sock: Any = None):
        self._r, self._w, self.what, self._proc, self._sock = rfile, wfile, what, proc, sock
        self._lock = threading.Lock()
        self._broken = False

    @property
    def exited(self) -> bool:
        return self._broken or (self._proc is not None and self._proc.poll() is not None)

    def request(self, op: str, **kwargs: Any) -> Any:
        """Send one request and wait for its reply; a server-side exception becomes :class:`TrackingError`."""
        with self._lock:
            cause: BaseException | None = None
            try:
                self._w.write(json.dumps({"op": op, **kwargs}) + "\n")
                self._w.flush()
                line = self._r.readline()
            except (OSError, ValueError) as exc:  # ValueError: I/O on a closed file
                line, cause = "", exc
            if not line:
                self._broken = True
                status = f" (status {self._proc.poll()})" if self._proc is not None else ""
                raise TrackingError(f"the MLflow tracking worker exited{status} during {op!r}; see {self.what}") from cause
            reply = json.loads(line)
        if reply.get("stale"):
            raise _Stale(reply["error"])
        if "error" in reply:
            message = reply["error"]
            if "readonly" in message.replace("-", "").replace(" ", "").lower():
                message += (" — the MLflow store is read-only for this user: make it (and its folder) writable, point "
                            "MLFLOW_TRACKING_URI or tracking.uri at a writable store, or set tracking.enabled: false")
            raise TrackingError(message)
        return reply.get("ok")

    def close(self) -> None:
        """Hang up; a private worker ends on the EOF and is reaped."""
        for f in (self._w, self._r):
            with contextlib.suppress(OSError, ValueError):
                f.close()
        if self._sock is not None:
            self._sock.close()
        if self._proc is not None:
            try:
                self._proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait()
        self._broken = True


_channel: _Channel | None = None
_daemon_retired = False  # set when the daemon gave up a replaced store: use private workers
_atexit_registered = False


def _runtime_dir() -> Path:
    """``<tmp>/umdepth-<uid>``, private to the user (the daemon's socket and log live there)."""
    import tempfile

    d = Path(tempfile.gettempdir()) / f"umdepth-{os.getuid()}"
    d.mkdir(mode=0o700, exist_ok=True)
    if d.stat().st_uid != os.getuid():
        raise TrackingError(f"{d} belongs to another user")
    return d


def _code_version() -> str:
    """Daemons are per code version: an edited tracking.py or another interpreter gets its own."""
    return hashlib.sha256(Path(__file__).read_bytes() + sys.executable.encode()).hexdigest()[:16]


def _pkg_root() -> str:
    return str(Path(__file__).resolve().parents[1])  # the same umdepth/ as this process


def _try_socket(path: Path, version: str) -> _Channel | None:
    import socket

    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        sock.connect(str(path))
        ch = _Channel(sock.makefile("r", encoding="utf-8"), sock.makefile("w", encoding="utf-8"), f"{path.with_suffix('.log')}", sock=sock)
        if ch.request("hello") == version:
            return ch
        ch.close()
    except (OSError, TrackingError):
        sock.close()
    return None


def _connect() -> _Channel:
    """A channel to the user's MLflow daemon, started here if none runs; a private worker if that fails."""
    if os.environ.get("UMDEPTH_TRACKING_DAEMON", "1") != "0" and not _daemon_retired:
        with contextlib.suppress(OSError, subprocess.SubprocessError, TrackingError):  # -> the private worker below
            version = _code_version()
            path = _runtime_dir() / f"mlflow-{version}.sock"
            ch = _try_socket(path, version)
            if ch is not None:
                return ch
            with open(path.with_suffix(".lock"), "w") as lock:
                fcntl.flock(lock, fcntl.LOCK_EX)  # one process starts the daemon, the others connect to it
                ch = _try_socket(path, version)
                if ch is not None:
                    return ch
                with open(path.with_suffix(".log"), "ab") as log:
                    # Double fork (the intermediate child exits at once): the daemon is nobody's child,
                    # holds none of our pipes (`dvc repro` under capture_output must not wait for it).
                    code = (f"import os, sys\nif os.fork(): os._exit(0)\nos.setsid()\nsys.path.insert(0, {_pkg_root()!r})\n"
                            f"from umdepth.tracking import _serve_socket\n_serve_socket({str(path)!r}, {version!r})")
                    subprocess.run([sys.executable, "-c", code], stdin=subprocess.DEVNULL, stdout=log, stderr=log, check=True, timeout=30)
                import time

                deadline = time.monotonic() + 20.0
                while time.monotonic() < deadline:
                    ch = _try_socket(path, version)
                    if ch is not None:
                        return ch
                    time.sleep(0.02)
    code = f"import sys; sys.path.insert(0, {_pkg_root()!r}); from umdepth.tracking import _serve_pipe; _serve_pipe()"
    proc = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1)
    return _Channel(proc.stdout, proc.stdin, "its stderr above", proc=proc)


def prewarm() -> None:
    """Connect to the MLflow server process now (idempotent; it is started if none runs).

    MLflow is never imported in the caller: importing it costs ~3 s of CPU, paid once by a per-user
    daemon that serves every process (and exits after ``UMDEPTH_TRACKING_IDLE_S``, default 60 s, without
    a client). Call it first thing in a process that will :func:`start_run`, so a daemon being started
    imports MLflow while the caller imports torch; :func:`start_run` hangs up when tracking is disabled.
    ``UMDEPTH_TRACKING_DAEMON=0`` uses a private worker process instead.
    """
    global _channel
    if _channel is not None and _channel.exited:
        _close_channel()  # a dead server is replaced; its failure was reported to the request it broke
    if _channel is None:
        _channel = _connect()
        global _atexit_registered
        if not _atexit_registered:
            import atexit

            atexit.register(_close_channel)
            _atexit_registered = True


def _close_channel() -> None:
    global _channel
    if _channel is not None:
        _channel.close()
        _channel = None


class _Backend:
    """The MLflow side of a server process: one client per connection, calls serialised."""

    def __init__(self, version: str) -> None:
        self.version = version
        self._lock = threading.Lock()
        self._import_error: str | None = None
        self._mlflow: Any = None
        self._ready = threading.Event()
        self._stores: dict[str, Any] = {}  # sqlite uri -> (st_dev, st_ino) it was opened with
        self.stale = False
        threading.Thread(target=self._load, daemon=True).start()  # the import starts before a request arrives

    def _load(self) -> None:
        try:
            import mlflow.entities as entities
            from mlflow.tracking import MlflowClient

            self._mlflow = (entities, MlflowClient)
        except Exception as exc:  # noqa: BLE001 - reported on every request
            self._import_error = f"cannot import mlflow: {type(exc).__name__}: {exc}"
        finally:
            self._ready.set()

    def serve(self, rfile: Any, wfile: Any) -> None:
        """Answer one connection's requests until it hangs up."""
        conn: dict[str, Any] = {}
        for line in rfile:
            req = json.loads(line)
            op = req.pop("op")
            try:
                if op == "hello":
                    result: Any = self.version
                else:
                    self._ready.wait()
                    if self._import_error:
                        raise TrackingError(self._import_error)
                    with self._lock:
                        result = self._call(conn, op, req)
            except _Stale as exc:
                reply: dict[str, Any] = {"error": str(exc), "stale": True}
            except TrackingError as exc:
                reply = {"error": str(exc)}
            except Exception as exc:  # MLflow, sqlalchemy and the filesystem raise many types
                reply = {"error": f"MLflow {op} failed: {type(exc).__name__}: {exc}"}
            else:
                reply = {"ok": result}
            wfile.write(json.dumps(reply) + "\n")
            wfile.flush()

    def _call(self, conn: dict[str, Any], op: str, req: dict[str, Any]) -> Any:
        entities, MlflowClient = self._mlflow
        if op == "open":
            conn.update(cwd=req["cwd"], env=req["env"], uri=req["uri"])
        # Every call runs where, and with the MLflow settings that, its caller has (one server process
        # serves many callers): relative URIs and MLFLOW_* variables mean what they mean there.
        os.chdir(conn["cwd"])
        for key in [k for k in os.environ if k.startswith("MLFLOW_")]:
            del os.environ[key]
        os.environ.update(conn["env"])
        if op == "open":
            uri = req["uri"]
            self._check_same_file(uri)
            init_store(uri, timeout=req["timeout"])
            self._remember_file(uri)
            conn["client"] = client = MlflowClient(tracking_uri=uri)
            return _experiment_id(client, req["experiment"], uri)
        client = conn["client"]
        if op == "create_run":
            return client.create_run(req["experiment_id"], run_name=req["run_name"], tags=req["tags"]).info.run_id
        if op == "log_batch":
            client.log_batch(req["run_id"], params=[entities.Param(k, v) for k, v in req.get("params", [])],
                             metrics=[entities.Metric(k, v, ts, step) for k, v, ts, step in req.get("metrics", [])],
                             tags=[entities.RunTag(k, v) for k, v in req.get("tags", [])])
        elif op == "log_artifact":
            client.log_artifact(req["run_id"], req["path"], req["artifact_path"])
        elif op == "set_terminated":
            client.set_terminated(req["run_id"], status=req["status"])
        elif op == "close_killed":
            return _close_killed(client, req["experiment_id"], req["stage"])
        else:
            raise ValueError(f"unknown tracking request {op!r}")
        return None

    @staticmethod
    def _file_id(uri: str) -> tuple[int, int] | None:
        if not uri.startswith("sqlite:///"):
            return None
        try:
            st = os.stat(uri[len("sqlite:///"):])
        except OSError:
            return (-1, -1)
        return (st.st_dev, st.st_ino)

    def _check_same_file(self, uri: str) -> None:
        # MLflow caches one SQLAlchemy engine per URI for the life of the process: if the database
        # file was deleted or replaced since, that engine would write into the old file. This server
        # then retires (new callers start a fresh one) and this caller gets a private worker.
        if uri in self._stores and self._file_id(uri) != self._stores[uri]:
            self.stale = True
            raise _Stale(f"{uri} was replaced since this MLflow server opened it")

    def _remember_file(self, uri: str) -> None:
        fid = self._file_id(uri)
        if fid is not None:
            self._stores[uri] = fid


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
    runs = client.search_runs([experiment_id], filter_string=f"tags.`umdepth.stage` = '{stage_tag}' and attributes.status = 'RUNNING'",
                              max_results=100)
    killed = []
    for r in runs:
        tags = r.data.tags
        if not _process_alive(tags.get("umdepth.host"), tags.get("umdepth.pid")):
            client.set_terminated(r.info.run_id, status="KILLED")
            killed.append(r.info.run_id)
    return killed


class _Stale(TrackingError):
    """The server cannot serve this store any more; the caller retries with a private worker."""


def _serve_pipe() -> None:
    """A private worker (see :class:`_Channel`): requests on stdin until EOF."""
    reply_fd = os.dup(1)
    os.dup2(2, 1)  # MLflow's own prints go to stderr, not into the replies
    sys.stdout = sys.stderr
    _Backend("pipe").serve(sys.stdin, os.fdopen(reply_fd, "w", buffering=1))


def _serve_socket(path: str, version: str) -> None:
    """The per-user daemon: serve connections on ``path`` until idle for ``UMDEPTH_TRACKING_IDLE_S``."""
    import socket
    import time

    idle_s = float(os.environ.get("UMDEPTH_TRACKING_IDLE_S", "60"))
    backend = _Backend(version)
    srv = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    tmp = f"{path}.{os.getpid()}"
    srv.bind(tmp)
    os.replace(tmp, path)  # appears atomically, replacing a dead daemon's socket
    ino = os.stat(path).st_ino
    srv.listen(64)
    srv.settimeout(0.5)
    active = [0]
    last = [time.monotonic()]
    guard = threading.Lock()

    def handle(conn: Any) -> None:
        try:
            with conn, conn.makefile("r", encoding="utf-8") as r, conn.makefile("w", encoding="utf-8") as w:
                backend.serve(r, w)
        except OSError:
            pass  # the caller vanished
        finally:
            with guard:
                active[0] -= 1
                last[0] = time.monotonic()

    listening = True
    while True:
        try:
            conn, _ = srv.accept()
        except socket.timeout:
            with guard:
                idle = active[0] == 0 and time.monotonic() - last[0] > idle_s
            if listening and (idle or backend.stale):
                # Stop taking new callers (they start a fresh daemon), then serve whoever already
                # connected (the backlog) and exit when the last one hangs up.
                with contextlib.suppress(OSError):
                    if os.stat(path).st_ino == ino:
                        os.unlink(path)
                listening = False
                srv.settimeout(0.2)
                continue
            if not listening:
                with guard:
                    if active[0] == 0:
                        break
            continue
        with guard:
            active[0] += 1
        threading.Thread(target=handle, args=(conn,), daemon=True).start()
    srv.close()


def _experiment_id(client: Any, name: str, uri: str) -> str:
    exp = client.get_experiment_by_name(name)
    if exp is not None:
        return exp.experiment_id
    try:
        return client.create_experiment(name, artifact_location=_artifact_root(uri) and f"{_artifact_root(uri)}/{name}")
    except Exception:  # another process created it between the two calls
        exp = client.get_experiment_by_name(name)
        if exp is None:
            raise
        return exp.experiment_id


class Tracker:
    """Logging handle of one run; every method is a no-op when tracking is disabled."""

    def __init__(self, channel: _Channel | None, run_id: str | None):
        self._channel = channel
        self.run_id = run_id

    @property
    def active(self) -> bool:
        return self._channel is not None

    def log_params(self, params: Mapping[str, Any]) -> None:
        if not self.active:
            return
        flat = _flatten(params)
        items = [[k[:250], str(v)[:6000]] for k, v in sorted(flat.items())]
        for i in range(0, len(items), 100):  # MLflow's batch limit
            self._channel.request("log_batch", run_id=self.run_id, params=items[i : i + 100])

    def log_metrics(self, metrics: Mapping[str, float], step: int | None = None) -> None:
        if not self.active:
            return
        import time

        ts = int(time.time() * 1000)
        items = [[k, float(v), ts, int(step or 0)] for k, v in metrics.items() if v is not None]
        for i in range(0, len(items), 1000):
            self._channel.request("log_batch", run_id=self.run_id, metrics=items[i : i + 1000])

    def set_tags(self, tags: Mapping[str, Any]) -> None:
        if not self.active:
            return
        self._channel.request("log_batch", run_id=self.run_id, tags=[[k, str(v)] for k, v in tags.items()])

    def log_artifact(self, path: str | os.PathLike[str], artifact_path: str | None = None) -> None:
        if self.active:
            self._channel.request("log_artifact", run_id=self.run_id, path=str(Path(path).resolve()), artifact_path=artifact_path)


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

    The run ends FINISHED on success and FAILED on an exception (which propagates). MLflow calls run in
    the MLflow server process (:func:`prewarm`), synchronously; their failures raise :class:`TrackingError`.
    """
    if not cfg.enabled:
        _close_channel()  # a prewarmed connection is not needed
        yield Tracker(None, None)
        return
    uri = tracking_uri(cfg)
    if uri.startswith(("http://", "https://")):
        _probe(uri, cfg.probe_timeout_s)  # fail fast here, before waiting for the server's MLflow import
    global _channel, _daemon_retired
    prewarm()
    assert _channel is not None
    mlflow_env = {k: v for k, v in os.environ.items() if k.startswith("MLFLOW_")}
    opening = {"uri": uri, "experiment": cfg.experiment, "timeout": cfg.probe_timeout_s, "cwd": os.getcwd(), "env": mlflow_env}
    try:
        exp_id = _channel.request("open", **opening)
    except _Stale:
        _close_channel()
        _daemon_retired = True  # this process: a private worker from now on
        prewarm()
        assert _channel is not None
        exp_id = _channel.request("open", **opening)
    channel = _channel
    import socket

    killed = channel.request("close_killed", experiment_id=exp_id, stage=stage)
    if killed:
        print(f"{stage}: MLflow run(s) {', '.join(killed)} of this stage were left RUNNING by a killed process: marked KILLED", flush=True)
    all_tags = {
        "umdepth.host": socket.gethostname(),
        "umdepth.pid": str(os.getpid()),
        "umdepth.stage": stage,
        "umdepth.git_commit": git_commit(),
        "umdepth.params_hash": params_hash(dict(params or {})),
    }
    if os.environ.get("DVC_EXP_NAME"):
        all_tags["dvc.exp_name"] = os.environ["DVC_EXP_NAME"]
    all_tags.update({k: str(v) for k, v in (tags or {}).items()})
    run_id = channel.request("create_run", experiment_id=exp_id, run_name=run_name or stage, tags=all_tags)
    tracker = Tracker(channel, run_id)
    status = "FAILED"
    try:
        if params:
            tracker.log_params(params)
        yield tracker
        status = "FINISHED"
    finally:
        channel.request("set_terminated", run_id=run_id, status=status)
