"""Batch-run executors: a small interface (submit -> future) with a process-pool and a thread implementation."""

# A batch run goes as fast as possible and writes its MCAP log through the engine's recorder. Stop requests and
# progress travel through tiny files in a control directory, so a worker needs nothing but the filesystem
# (a Dask executor can implement the same interface later).

from __future__ import annotations

import ctypes
import json
import multiprocessing
import os
import signal
import sys
import threading
import time
from concurrent.futures import Future, ProcessPoolExecutor, ThreadPoolExecutor
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

from server.runs.precheck import infeasible_note, precheck_file

if TYPE_CHECKING:  # imported where used: a spawned worker unpickles worker_init from this module, and must
    # install its parent-death watch at once, not after seconds of importing the engine on a loaded machine
    from rsv_engine.mission.scenario import Scenario

__all__ = ["Executor", "ProcessExecutor", "RunFuture", "ThreadExecutor", "run_batch", "worker_init"]

CHECK_PERIOD_S = 0.25  # how often a worker looks for a stop request and writes its progress
FRAME_PERIOD_S = 1.0  # how often a worker writes a progress frame (what the dashboard shows of a batch run)
BATCH_CHUNK_STEPS = 50  # most steps per Simulation.advance call (the compiled kernel stops earlier, at CVT steps)
PARENT_POLL_S = 0.5  # how often a pool worker's watchdog looks for its server (getppid fallback)
ORPHAN_GRACE_S = 3.0  # an orphaned worker's run gets this long to finish its log, then the worker exits
PR_SET_PDEATHSIG = 1  # linux/prctl.h


class _Orphan:
    """A pool worker's view of its server: set once the server died (signal or watchdog)."""

    dead = threading.Event()
    idle = threading.Event()  # no batch run in progress in this worker


def _request_parent_death_signal(sig: int) -> bool:
    """Ask Linux to send `sig` to this process when its parent dies (prctl); False where unsupported."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return int(libc.prctl(PR_SET_PDEATHSIG, sig, 0, 0, 0)) == 0
    except (OSError, AttributeError):
        return False


def _orphaned() -> None:
    """The server is gone: let a run in progress finish its log (it polls `_Orphan.dead`), then exit."""
    _Orphan.dead.set()
    _Orphan.idle.wait(ORPHAN_GRACE_S)
    # os._exit: the pool's queues and the result pipe lead to a dead process; nothing left to flush.
    os._exit(0)


def _watch_parent(parent_pid: int) -> None:
    while os.getppid() == parent_pid:
        time.sleep(PARENT_POLL_S)
    _orphaned()


def worker_init(parent_pid: int) -> None:
    """Pool-worker initializer: exit within ~ORPHAN_GRACE_S + 0.5 s of the server's death, whatever killed it.

    Two mechanisms: the kernel's parent-death signal (SIGTERM, at once; Linux) and a thread polling
    getppid() (everywhere; also covers a parent that died before prctl took effect). A run in progress
    sees `_Orphan.dead`, stops and finishes its log; an idle worker exits at once.
    """
    _Orphan.idle.set()
    if os.getppid() != parent_pid:
        os._exit(0)

    def on_term(signum: int, frame: Any) -> None:
        # PDEATHSIG fires when the *thread* that spawned us exits (a request thread of a live server, too),
        # and a service manager may signal the whole group: only a changed parent means the server is gone.
        if os.getppid() != parent_pid:
            threading.Thread(target=_orphaned, daemon=True).start()

    signal.signal(signal.SIGTERM, on_term)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C goes to the server, which stops the runs itself
    _request_parent_death_signal(signal.SIGTERM)
    threading.Thread(target=_watch_parent, args=(parent_pid,), name="rsv-parent-watch", daemon=True).start()


class RunFuture(Protocol):
    """What `Executor.submit` returns (a concurrent.futures.Future satisfies it)."""

    def done(self) -> bool: ...
    def running(self) -> bool: ...
    def cancel(self) -> bool: ...
    def cancelled(self) -> bool: ...
    def result(self, timeout: float | None = None) -> dict[str, Any]: ...
    def add_done_callback(self, fn: Any) -> None: ...


class Executor(Protocol):
    """Runs batch simulations somewhere else than the event loop."""

    def submit(self, run_id: str, scenario: Scenario, log_path: Path) -> RunFuture: ...
    def request_stop(self, run_id: str) -> None: ...
    def progress(self, run_id: str) -> float | None: ...
    def latest_frame(self, run_id: str) -> dict[str, Any] | None: ...
    def shutdown(self, *, wait: bool = True) -> None: ...


def _stop_file(control_dir: Path, run_id: str) -> Path:
    return control_dir / f"{run_id}.stop"


def _progress_file(control_dir: Path, run_id: str) -> Path:
    return control_dir / f"{run_id}.progress"


def _frame_file(control_dir: Path, run_id: str) -> Path:
    return control_dir / f"{run_id}.frame"


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def run_batch(
    run_id: str, scenario_json: str, log_path: str, control_dir: str, watch_parent: bool = False
) -> dict[str, Any]:
    """Worker entry point: simulate to the end (or a stop request), write the log; returns the outcome."""
    from rsv_engine.mission.scenario import Scenario

    scenario = Scenario.model_validate_json(scenario_json)
    control = Path(control_dir)
    stop_path, progress_path = _stop_file(control, run_id), _progress_file(control, run_id)
    parent = os.getppid()
    _Orphan.idle.clear()
    try:
        check = precheck_file(control, run_id)
        if check.exists():  # the plan-time check was too costly for the request: here, before any step
            check.unlink(missing_ok=True)
            note = infeasible_note(scenario)
            if note is not None:
                for p in (stop_path, progress_path):
                    p.unlink(missing_ok=True)
                return {"error": note, "stopped": False, "sim_time_s": 0.0, "summary": None, "events": [],
                        "n_edits": 0, "H": None}
        return _simulate(scenario, log_path, stop_path, progress_path, watch_parent, parent,
                         frame_path=_frame_file(control, run_id), run_id=run_id)
    finally:
        _Orphan.idle.set()


def _simulate(
    scenario: Scenario, log_path: str, stop_path: Path, progress_path: Path, watch_parent: bool, parent: int,
    *, frame_path: Path | None = None, run_id: str = "",
) -> dict[str, Any]:
    from rsv_engine.log.recorder import McapRecorder
    from rsv_engine.sim.simulation import Simulation
    from server.runs.logcap import LogCap  # RSV_MAX_LOG_MB (harden-server)

    recorder = McapRecorder(Path(log_path))
    sim = Simulation(scenario, observers=[recorder, *LogCap.from_file(stop_path.with_suffix(".cap"), log_path)])
    frames = _ProgressFrames(run_id) if frame_path is not None else None
    stopped = False
    next_check = next_frame = 0.0
    error: str | None = None
    summary: dict[str, Any] | None = None
    try:
        while not sim.done:
            sim.advance(BATCH_CHUNK_STEPS)  # several compiled steps per call (one with the numpy engine)
            now = time.monotonic()
            if now >= next_check:
                next_check = now + CHECK_PERIOD_S
                # A dead server (our parent re-parented away) or a stop request ends the run cleanly.
                if stop_path.exists() or (watch_parent and (_Orphan.dead.is_set() or os.getppid() != parent)):
                    stopped = True
                    break
                _write_atomic(progress_path, json.dumps({"t_s": sim.t_s}))
                if frames is not None and frame_path is not None and now >= next_frame:
                    next_frame = now + FRAME_PERIOD_S
                    _write_atomic(frame_path, frames.text(sim))
    except Exception as exc:  # the engine, the log cap or the disk (ENOSPC): the run fails at the time it reached
        error = f"{type(exc).__name__}: {exc}"
    finally:
        try:
            summary = sim.finish()
        except Exception as exc:
            error = error or f"{type(exc).__name__}: {exc}"
        finally:
            try:
                recorder.close()  # idempotent: a finished file even when finish() raised
            except Exception as exc:  # a full disk: the log is recoverable up to its last flush
                error = error or f"{type(exc).__name__}: {exc} (closing the log)"
            for p in (stop_path, progress_path, *([frame_path] if frame_path is not None else [])):
                p.unlink(missing_ok=True)
    return {
        "error": error,
        "stopped": stopped,
        "sim_time_s": sim.t_s,
        "summary": summary,
        "events": [e.to_dict() for e in sim.events],
        "n_edits": len(sim.edits),
        "H": None if sim.partition is None else float(sim.partition.H),
    }


class _ProgressFrames:
    """Stream frames of a batch run at a low rate, built in the worker (the server only reads them)."""

    def __init__(self, run_id: str) -> None:
        from server.runs.frames import FRAME_EVENTS, _PartitionCache

        self.run_id = run_id
        self.cache = _PartitionCache()
        self.n_events = FRAME_EVENTS

    def text(self, sim: Any) -> str:
        from collections import deque

        from server.runs.frames import build_frame

        events = deque(e.to_dict() for e in sim.events[-self.n_events:])
        frame = build_frame(sim, run_id=self.run_id, status="running", cache=self.cache, events=events,
                            n_events=len(sim.events), edits=deque(), n_edits=len(sim.edits))
        return json.dumps(frame, separators=(",", ":"))


class _FileControlled:
    """Stop flags and progress through files in `control_dir`."""

    def __init__(self, control_dir: Path) -> None:
        self.control_dir = control_dir
        control_dir.mkdir(parents=True, exist_ok=True)

    def request_stop(self, run_id: str) -> None:
        """Ask the worker of `run_id` to stop (it finishes its log)."""
        _stop_file(self.control_dir, run_id).touch()

    def progress(self, run_id: str) -> float | None:
        """Simulated time reached by the worker of `run_id`, if it reported any."""
        try:
            return float(json.loads(_progress_file(self.control_dir, run_id).read_text())["t_s"])
        except (OSError, ValueError, KeyError):
            return None

    def latest_frame(self, run_id: str) -> dict[str, Any] | None:
        """The last progress frame the worker of `run_id` wrote (None before its first, or after its end)."""
        try:
            frame: dict[str, Any] = json.loads(_frame_file(self.control_dir, run_id).read_text())
        except (OSError, ValueError):
            return None
        return frame

    def _args(self, run_id: str, scenario: Scenario, log_path: Path) -> tuple[str, str, str, str]:
        _stop_file(self.control_dir, run_id).unlink(missing_ok=True)
        return run_id, scenario.model_dump_json(), str(log_path), str(self.control_dir)


class ProcessExecutor(_FileControlled):
    """A ProcessPoolExecutor (spawned workers: the server has threads, so no fork) sized to the cores."""

    def __init__(self, control_dir: Path, *, workers: int | None = None) -> None:
        super().__init__(control_dir)
        self.workers = workers or os.cpu_count() or 1
        self._pool = ProcessPoolExecutor(
            max_workers=self.workers,
            mp_context=multiprocessing.get_context("spawn"),
            initializer=worker_init,
            initargs=(os.getpid(),),
        )

    def submit(self, run_id: str, scenario: Scenario, log_path: Path) -> Future[dict[str, Any]]:
        """Queue a batch run."""
        return self._pool.submit(run_batch, *self._args(run_id, scenario, log_path), True)

    def shutdown(self, *, wait: bool = True) -> None:
        """Cancel queued runs and (optionally) wait for the running ones."""
        self._pool.shutdown(wait=wait, cancel_futures=True)


class ThreadExecutor(_FileControlled):
    """Batch runs on threads of this process (development, tests, platforms without multiprocessing)."""

    def __init__(self, control_dir: Path, *, workers: int | None = None) -> None:
        super().__init__(control_dir)
        self.workers = workers or os.cpu_count() or 1
        self._pool = ThreadPoolExecutor(max_workers=self.workers, thread_name_prefix="rsv-batch")

    def submit(self, run_id: str, scenario: Scenario, log_path: Path) -> Future[dict[str, Any]]:
        """Queue a batch run."""
        return self._pool.submit(run_batch, *self._args(run_id, scenario, log_path))

    def shutdown(self, *, wait: bool = True) -> None:
        """Cancel queued runs and (optionally) wait for the running ones."""
        self._pool.shutdown(wait=wait, cancel_futures=True)


class _DaskRunFuture:
    """A distributed.Future seen through the `RunFuture` protocol (callbacks get this wrapper)."""

    def __init__(self, fut: Any, progress_path: Path, stop_path: Path) -> None:
        self._fut = fut
        self._progress_path = progress_path
        self._stop_path = stop_path

    def done(self) -> bool:
        return bool(self._fut.done())

    def running(self) -> bool:
        # Dask does not tell a queued task from a running one without asking the scheduler; a worker that
        # started writes its progress file within CHECK_PERIOD_S.
        return not self.done() and self._progress_path.exists()

    def cancel(self) -> bool:
        """Cancel a queued run (True); a started one must be stopped through its stop file (False)."""
        if self.done() or self.running():
            return False
        self._stop_path.touch()  # in case it starts right now: it stops at its first check
        self._fut.cancel()
        return True

    def cancelled(self) -> bool:
        return self._fut.status == "cancelled"

    def result(self, timeout: float | None = None) -> dict[str, Any]:
        return self._fut.result(timeout=timeout)

    def add_done_callback(self, fn: Any) -> None:
        self._fut.add_done_callback(lambda _f: fn(self))


class DaskExecutor(_FileControlled):
    """Batch runs on Dask (`RSV_EXECUTOR=dask`): an embedded LocalCluster on 127.0.0.1 with `workers`
    single-threaded worker processes, or the scheduler at `scheduler` / $RSV_DASK_SCHEDULER.

    Workers write the run's log and read stop flags in the data dir, so an external cluster's workers must
    share that filesystem (same machine or a shared mount). `client` is also the pool of the service's sweeps.
    """

    def __init__(self, control_dir: Path, *, workers: int | None = None, scheduler: str | None = None) -> None:
        super().__init__(control_dir)
        self.workers = workers or os.cpu_count() or 1
        self.scheduler = scheduler
        self._lock = threading.Lock()
        self._client: Any = None
        self._cluster: Any = None
        self.security: Any = None  # the embedded cluster's TLS credentials

    @property
    def client(self) -> Any:
        """The distributed.Client (the embedded cluster starts on first use: ~2-5 s)."""
        with self._lock:
            if self._client is None:
                from distributed import Client, LocalCluster

                from rsv_engine.sweep.cluster import LOOPBACK_ANY_PORT, SCHEDULER_ENV

                address = self.scheduler or os.environ.get(SCHEDULER_ENV) or None
                if address:
                    self._client = Client(address, timeout="20s")
                else:
                    import dask
                    from distributed.security import Security

                    # Mutual TLS with a certificate made for this process alone: a local process that finds the
                    # scheduler's port cannot connect (a Dask client runs arbitrary code on the workers).
                    self.security = Security.temporary()
                    # Workers forked from a forkserver that imported Dask once: a new worker watches its parent
                    # at once, where a spawned one imports Dask for seconds first, outliving a killed server.
                    # (Set for good: a restarted worker starts the same way.)
                    dask.config.set({"distributed.worker.multiprocessing-method": "forkserver"})
                    with dask.config.set({"distributed.worker.profile.enabled": False}):  # see cluster.py
                        self._cluster = LocalCluster(
                            n_workers=self.workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                            scheduler_port=0, protocol="tls://", security=self.security,
                            dashboard_address=LOOPBACK_ANY_PORT, worker_dashboard_address=LOOPBACK_ANY_PORT,
                            # Each worker dies with the server, its parent (server/runs/dask_watch.py).
                            preload=["server.runs.dask_watch"])
                    self._client = Client(self._cluster, security=self.security)
            return self._client

    def submit(self, run_id: str, scenario: Scenario, log_path: Path) -> _DaskRunFuture:
        """Queue a batch run on the cluster."""
        args = self._args(run_id, scenario, log_path)
        # watch_parent: a worker whose parent (the server's nanny, or an external worker's own) dies stops the run.
        fut = self.client.submit(run_batch, *args, True, key=f"rsv-batch-{run_id}", pure=False)
        return _DaskRunFuture(fut, _progress_file(self.control_dir, run_id), _stop_file(self.control_dir, run_id))

    def shutdown(self, *, wait: bool = True) -> None:
        """Close the client and the embedded cluster (its worker processes end with it)."""
        with self._lock:
            client, cluster = self._client, self._cluster
            self._client = self._cluster = None
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
