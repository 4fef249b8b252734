"""The diagnosis' model evaluations: every sweep it needs, cached by a hash of its scenario and
run as independent jobs through an executor.

A sweep is run into ``CACHE/<hash>/run.h5`` (with its ``scenario.json``), the hash that of the
scenario's settings, so a scenario already run is read back and an interrupted diagnosis resumes
(a half-written run file resumes from its last state; :func:`tiknee.knee.sweep.run_sweep`), with
the same numbers. The executor is local processes by default, or a Dask distributed cluster
(``dask.distributed.Client``; its workers must see the cache folder). A measurement model (the
virtual sensor) is applied to a run file in this process: it needs no job.
"""

from __future__ import annotations

import hashlib
import os
import sys
import threading
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

import numpy as np

from ..io.runfile import scenario_json

_WORKER_READY = False


def scenario_hash(scenario) -> str:
    """The cache key of a scenario: the first 16 hex digits of the SHA-256 of its settings' JSON."""
    return hashlib.sha256(scenario_json(scenario.as_dict()).encode()).hexdigest()[:16]


def solve(text: str, path: str, threads: int | None = 1) -> str:
    """One job: run (or resume) the sweep of the scenario file ``text`` into ``path``. Returns ""
    when done, else the failure's one line (its finished states stay in the file). Runs in a
    worker process; Taichi is started once per worker (on ``threads`` CPU threads)."""
    from ..io.scenario_file import parse_scenario
    from ..registry import classes, finished

    _, scenario = parse_scenario(text, classes(), path)
    with _locked(Path(path).parent / "lock"):  # one solver per sweep, across processes and machines
        if finished(Path(path), len(scenario.moments_nm)):
            return ""
        return _solve(scenario, path, threads)


def _locked(path: Path):
    """An exclusive lock on ``path`` (fcntl; a no-op where there is none), held for the ``with``."""
    import contextlib

    @contextlib.contextmanager
    def held():
        try:
            import fcntl
        except ImportError:  # not POSIX: one diagnosis per cache folder
            yield
            return
        with open(path, "a") as fh:
            fcntl.flock(fh, fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(fh, fcntl.LOCK_UN)

    return held()


def _solve(scenario, path: str, threads: int | None) -> str:
    global _WORKER_READY
    if not _WORKER_READY:
        from ..runtime import init_taichi

        init_taichi("cpu", "f64", **({"cpu_max_num_threads": threads} if threads else {}))
        _WORKER_READY = True
    from ..knee.sweep import run_sweep
    from ..solver import SolverError

    try:
        run_sweep(scenario, path, resume=Path(path).exists(), progress=False,
                  metadata={"backend": "cpu", "precision": "f64"})
    except SolverError as exc:
        return f"{scenario.name} sweep failed: {str(exc).strip().splitlines()[-1][:300]}"
    return ""


def _end_with_the_diagnosis(parent: int) -> None:
    """A local worker's start: a thread that ends the worker once its parent, the diagnosis, is
    gone (killed included), so that no worker goes on solving, or waits for jobs, alone. A
    sweep cut short so is resumed by the next diagnosis, as after a kill; its lock ends with the
    process. (Not ``PR_SET_PDEATHSIG``: the pool starts its workers from whichever thread submits,
    and that signal comes when the starting thread ends.)"""
    import time

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(WATCH_S)
        os._exit(1)

    threading.Thread(target=watch, name="parent watch", daemon=True).start()


WATCH_S = 1.0
"""Seconds between a local worker's checks that the diagnosis that started it is alive."""


def sweeps_per_worker(scenario) -> int:
    """Sweeps a local worker process runs before it is replaced by a fresh one.

    A process keeps what Taichi allocated for every model it built, and pays Taichi's start and
    the compilation of every kernel once per process (measured on the 3 mm knee, 5 states: the
    first sweep of a process 18.2 s, the next three 10.0-11.6 s; the resident memory grew by
    0.14 GB a sweep, 0.35 to 0.76 GB over four). Coarse knees (elements of 2 mm and more): 8,
    about 1.1 GB; the pool is replaced when it is idle past that share, so one large batch of jobs
    can take a process beyond it. Finer ones, whose models are 10-30 times larger: one."""
    return 8 if getattr(scenario, "element_size", 0.0) >= 2.0 else 1


class Evaluator:
    """Runs and reads the sweeps of scenarios under ``cache``.

    Local sweeps run in worker processes replaced after :func:`sweeps_per_worker` sweeps. A Dask
    worker keeps its process: Taichi then
    holds every model it built, so start long-running Dask workers with a lifetime
    (``dask worker --lifetime 30m --lifetime-restart``) or a memory limit.

    ``workers``: local worker processes (default 2, this machine's cores); ``dask``: the address
    of a Dask scheduler (``tcp://host:8786``) or a ``dask.distributed.Client`` to run the jobs on
    instead; ``progress``: a callable told the number of jobs finished."""

    def __init__(self, cache: str | Path, *, workers: int = 2, dask=None, progress=None):
        self.cache = Path(cache)
        self.cache.mkdir(parents=True, exist_ok=True)
        self.workers = max(1, int(workers))
        self.dask = dask
        self.progress = progress
        self.sweeps_run = 0  # jobs this evaluator ran (not read back from the cache)
        self._pools = {}  # sweeps per worker (sweeps_per_worker) -> [local pool, jobs given, jobs running]
        self._client = None
        self._data = {}
        self._inflight = {}
        self._lock = threading.Lock()

    # -- jobs -------------------------------------------------------------------------------
    def adopt(self, run: Path, scenario) -> None:
        """Take an existing run file of ``scenario`` (its stored settings) into the cache, so it is not run again."""
        import shutil

        p = self.path(scenario)
        if not p.exists():
            p.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(run, p)

    def path(self, scenario) -> Path:
        return self.cache / scenario_hash(scenario) / "run.h5"

    def ensure(self, scenarios: list) -> list[str]:
        """Run every scenario not finished in the cache (as parallel jobs); returns per scenario ""
        or its failure. Safe to call from several threads: a sweep another call is running is
        waited for, not started twice."""
        from ..io.scenario_file import scenario_text
        from ..registry import finished, name_of

        out = [""] * len(scenarios)
        waits = []
        with self._lock:
            for i, sc in enumerate(scenarios):
                p = self.path(sc)
                failed = p.parent / "failed.txt"
                key = str(p)
                if key in self._inflight:
                    waits.append((i, key, self._inflight[key], False))
                elif failed.exists():
                    out[i] = failed.read_text().strip()
                elif not finished(p, len(sc.moments_nm)):
                    p.parent.mkdir(parents=True, exist_ok=True)
                    text = scenario_text(name_of(sc), sc)
                    (p.parent / "scenario.json").write_text(text)
                    fut = self._submit(text, key, sweeps_per_worker(sc))
                    self._inflight[key] = fut
                    waits.append((i, key, fut, True))
        for i, key, fut, mine in waits:
            lost = False
            try:
                msg = fut.result()
            except Exception as exc:  # a worker that died (memory, a signal) or a lost cluster
                msg = f"the sweep's worker failed: {type(exc).__name__}: {str(exc).strip()[:200]}"
                lost = True
                if isinstance(exc, BrokenProcessPool):
                    with self._lock:  # the next job starts a fresh pool
                        self._pools = {k: e for k, e in self._pools.items() if not getattr(e[0], "_broken", False)}
            out[i] = msg
            if mine:
                with self._lock:
                    self._inflight.pop(key, None)
                    self.sweeps_run += 1
                if msg and not lost:  # a solver's failure is the scenario's: remembered; a lost worker is not
                    (Path(key).parent / "failed.txt").write_text(msg + "\n")
                if self.progress is not None:
                    self.progress(1)
        return out

    def _submit(self, text: str, path: str, per_worker: int = 1):
        if self.dask is not None:
            from distributed import Client

            if self._client is None:
                self._client = self.dask if isinstance(self.dask, Client) else Client(self.dask)
            return self._client.submit(solve, text, path, pure=False)
        for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
            os.environ.setdefault(name, "1")  # each worker one thread throughout, as Dask's workers run
        for _ in range(2):
            entry = self._pools.get(per_worker)
            if entry is not None and entry[1] >= self.workers * per_worker and all(f.done() for f in entry[2]):
                entry[0].shutdown()  # idle and past its share: its processes end, fresh ones follow
                del self._pools[per_worker]
                entry = None
            if entry is None:
                import multiprocessing

                # Fine knees: a fresh process per sweep (max_tasks_per_child=1; 3.10 has no limit
                # and keeps its workers). Coarse ones: the pool is replaced when it is idle and has
                # run its share, since max_tasks_per_child above 1 deadlocked a diagnosis in 3.11
                # (a worker that reached its limit was not replaced while jobs waited).
                limit = {"max_tasks_per_child": 1} if per_worker == 1 and sys.version_info >= (3, 11) else {}
                entry = self._pools[per_worker] = [ProcessPoolExecutor(
                    max_workers=self.workers, mp_context=multiprocessing.get_context("spawn"),
                    initializer=_end_with_the_diagnosis, initargs=(os.getpid(),), **limit), 0, []]
            try:
                fut = entry[0].submit(solve, text, path)
            except BrokenProcessPool:  # a worker died (memory, a signal): a fresh pool, once
                self._pools.pop(per_worker, None)
                continue
            entry[1] += 1
            entry[2] = [f for f in entry[2] if not f.done()] + [fut]
            return fut
        raise RuntimeError("the local worker processes keep dying; see the system log (memory?)")

    def close(self) -> None:
        for entry in self._pools.values():
            entry[0].shutdown()
        self._pools = {}
        if self._client is not None and self._client is not self.dask:
            self._client.close()
        self._client = None

    # -- results ----------------------------------------------------------------------------
    def curves(self, scenario, sensor) -> dict:
        """The recorded curves (name -> (states,) array, with ``moment_Nm``) of a finished
        scenario's run through a sensor."""
        return self.sensor_data(scenario).record(sensor)

    def sensor_data(self, scenario):
        """The :class:`~tiknee.diagnose.sensor.SensorData` of a finished scenario's run (read once)."""
        from .sensor import SensorData

        key = str(self.path(scenario))
        with self._lock:
            if key not in self._data:
                self._data[key] = SensorData.read(key)
            return self._data[key]


def stack(curves: dict, rows: list[tuple[str, int]]) -> np.ndarray:
    """The model's values at the data's (curve, state position) rows."""
    return np.array([curves[c][k] for c, k in rows], float)

