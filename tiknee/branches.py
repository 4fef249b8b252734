"""A run's independent branches solved side by side, in worker processes, written in order.

A run's states (:class:`~tiknee.runner.StateSpec`) form a tree: each starts from its parent. The
states from the first one a run file lacks on split into **chains** (:func:`chains`): runs of
states each starting from the one before, a chain's first state from a state before it. The
knee sweep has two, the varus moments from 0 N m and the valgus moments from 0 N m, and once
state 0 is solved they do not depend on each other.

:func:`run_states_side_by_side` solves the first chain in this process and hands each other
chain to one of ``jobs - 1`` worker processes once the state it starts from is solved. A worker
starts Taichi as this process did (backend, precision, CPU threads), builds its own solver with
the caller's ``setup`` and restores the parent's snapshot, as a resumed run does. The states
come back here and are written in index order (:meth:`~tiknee.io.RunWriter.write_state`), with
the restart arrays and the failure record of the serial loop (:func:`~tiknee.runner.run_states`).
The answers are those of the serial run bit for bit: every state starts from the same snapshot
and the kernels' sums run in a fixed order whatever the thread count (tested).

A state solved ahead of an earlier one waits in memory until the earlier ones are written: an
interruption (Ctrl-C, a kill) loses those, and ``--resume`` solves them again. A state that fails
ends the run as in the serial loop: the states before it are written (their chains run to
it), its failure is recorded and its error raised here. A worker that ends without reporting
its states (one that cannot start, is killed or runs out of memory) leaves them to this
process, from the last state it reported. Only the Taichi options above reach a worker.
"""

from __future__ import annotations

import multiprocessing
import multiprocessing.connection
import pickle
import queue
import signal
import threading
from typing import Callable, Sequence

from .runner import (StateSpec, check_parents, flatten_snapshot, record_failure, run_states, step_monitor,
                     unflatten_snapshot, write_solved)

WAIT_S = 1.0
"""Seconds between the checks that the parent is alive while a worker waits for a chain."""


def chains(specs: Sequence[StateSpec], start: int) -> list[list[int]]:
    """The states ``start`` on as chains, in order of their first state: within a chain each
    state starts from the one before; a chain's first state starts from a state before it (or
    from the reference state, -1)."""
    return chains_of([s.parent for s in specs], start)


def chains_of(parents: Sequence[int], start: int) -> list[list[int]]:
    """:func:`chains` from the states' parents alone (a run's plan, before its model is built)."""
    out: list[list[int]] = []
    for i in range(start, len(parents)):
        if out and parents[i] == i - 1 and out[-1][-1] == i - 1:
            out[-1].append(i)
        else:
            out.append([i])
    return out


def runtime_of_this_process() -> dict:
    """The backend, precision and CPU threads Taichi runs on here, for a worker to start alike."""
    import taichi as ti

    return {"backend": "cuda" if ti.cfg.arch == ti.cuda else "cpu",
            "precision": "f32" if ti.cfg.default_fp == ti.f32 else "f64",
            "cpu_max_num_threads": int(ti.cfg.cpu_max_num_threads)}


def _failure(exc: BaseException) -> tuple:
    """(class name, message, the exception pickled or None): how a worker reports a failure."""
    try:
        blob = pickle.dumps(exc)
        pickle.loads(blob)
    except Exception:
        blob = None
    return type(exc).__name__, str(exc), blob


def _end_with_the_parent() -> None:
    """Have the kernel end this process when its parent ends (Linux: ``PR_SET_PDEATHSIG``), so
    that a worker of a main process killed with ``kill -9`` does not go on alone; elsewhere
    the worker sees its parent gone while it waits for a chain. A parent that died before the
    signal was asked for (while this process started) sends none: this process then ends here,
    for it would otherwise wait on a job its parent left half-written in the inbox."""
    import ctypes
    import os
    import sys

    parent = multiprocessing.parent_process()
    if sys.platform.startswith("linux"):
        try:
            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # 1: PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass
    if parent is not None and os.getppid() != parent.pid:  # the parent is gone already
        os._exit(1)


class _Sender:
    """A worker's messages to the main process, pickled here and written by a thread of their
    own, so that the worker solves on while the main process is busy; the pipe's write end lives
    only in the worker, so a worker that dies mid-message ends in EOF there, not a hang."""

    def __init__(self, conn):
        self.conn, self.items = conn, queue.Queue()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        try:
            while (blob := self.items.get()) is not None:
                self.conn.send_bytes(blob)
        except OSError:  # the main process is gone: nothing more to say
            pass

    def put(self, msg) -> None:
        self.items.put(pickle.dumps(msg, protocol=pickle.HIGHEST_PROTOCOL))

    def close(self) -> None:
        self.items.put(None)
        self.thread.join()
        self.conn.close()


def _worker(setup: Callable, setup_args: tuple, runtime: dict, inbox, conn) -> None:
    """A worker process: start Taichi, ``setup(*setup_args)`` -> (solver, specs, record), say
    it is ready, then solve each chain it is sent, from the parent snapshot sent with it,
    reporting each state as (kind, state, payload). One that cannot start just ends: the main
    process sees its pipe close and solves its chain."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the main process handles Ctrl-C and ends the workers
    _end_with_the_parent()
    from .runtime import init_taichi

    out = _Sender(conn)
    try:
        backend, precision = runtime["backend"], runtime["precision"]
        options = {"cpu_max_num_threads": runtime["cpu_max_num_threads"]} if backend == "cpu" else {}
        try:
            init_taichi(backend, precision, **options)
            solver, specs, record = setup(*setup_args)
        except Exception:
            return
        out.put(("ready", None, None))
        parents = {s.parent for s in specs}
        parent = multiprocessing.parent_process()
        while True:
            try:
                job = inbox.get(timeout=WAIT_S)
            except queue.Empty:
                if parent is not None and not parent.is_alive():
                    return
                continue
            if job is None:
                return
            chain, snap = job
            i = chain[0]
            try:
                if snap is not None:
                    solver.restore(unflatten_snapshot(snap))
                for i in chain:
                    res = solver.solve_step(specs[i].load_step())
                    attrs, datasets = record(i, res, solver)
                    snapshot = solver.snapshot()  # at every state, as the serial loop does
                    out.put(("state", i, (attrs, datasets, flatten_snapshot(snapshot) if i in parents else None)))
            except Exception as exc:
                out.put(("failed", i, _failure(exc)))
    finally:
        out.close()


def run_states_side_by_side(solver, writer, specs: Sequence[StateSpec], record, *, jobs: int,
                            setup: Callable, setup_args: tuple, progress=None, stop_after: int | None = None,
                            timed: Callable | None = None) -> int:
    """Solve the states ``writer``'s file lacks, the chains side by side (module docstring);
    returns how many this call wrote. ``solver``, ``specs``, ``record``, ``progress``,
    ``stop_after`` and ``timed`` as for :func:`~tiknee.runner.run_states`; ``setup(*setup_args)``
    (a module-level function and picklable arguments) returns a worker's (solver, specs, record)
    for the same model and states. With ``jobs`` below 2, or a single chain left, this is the
    serial loop."""
    check_parents(specs)
    start = writer.n_complete
    todo = chains(specs, start)
    if jobs < 2 or len(todo) < 2:
        return run_states(solver, writer, specs, record, progress=progress, stop_after=stop_after, timed=timed)
    timed = timed or (lambda label, fn: fn)
    parents = [s.parent for s in specs]
    roots = {c[0]: c for c in todo}
    for r, c in roots.items():
        if parents[r] < 0 and c is not todo[0]:
            raise ValueError(f"state {r} ({specs[r].name}) starts from the reference state, which a solver that "
                             "has already run cannot return to")
    ctx = multiprocessing.get_context("spawn")
    workers: list[dict] = []
    starts = {parents[c[0]] for c in todo}  # the states the chains start from
    snaps: dict[int, dict] = {}      # restart arrays of solved states that a chain starts from
    done: dict[int, tuple] = {}      # solved states not yet written: (attrs, datasets, restart)
    failed: dict[int, tuple] = {}    # state -> (class name, message, the exception or None)
    pending = list(todo[1:])         # chains not handed out yet (the first is this process's)
    state = {"next": start, "written": 0}

    def first_failure() -> int:
        return min(failed) if failed else len(specs)

    def parent_ready(chain) -> bool:
        p = parents[chain[0]]
        return p < start or p in snaps

    def parent_snap(chain):
        p = parents[chain[0]]
        if p < 0:
            return None
        if p in snaps:
            return snaps[p]
        return dict(writer.restart(p))

    def flush() -> bool:
        """Write the solved states that come next; True once ``stop_after`` is reached."""
        while state["next"] in done:
            i = state["next"]
            attrs, datasets, restart = done.pop(i)
            write_solved(writer, specs, i, attrs, datasets, restart, timed)
            state["next"] += 1
            state["written"] += 1
            if progress is not None:
                progress.update(1)
            if stop_after is not None and state["written"] >= stop_after:
                return True
        return False

    def gone(w) -> None:
        """Worker ``w`` ended (its pipe closed): the states of its chain it did not report go
        back to be solved, from the last one it reported (or the chain's parent)."""
        w["gone"] = True
        w["conn"].close()
        chain, w["chain"] = w["chain"], None
        if chain is None:
            return
        lost = [i for i in chain if i >= state["next"] and i not in done and i not in failed]
        if not lost:
            return
        p = parents[lost[0]]
        if p >= start and p not in snaps:  # its snapshot: still waiting to be written, or in the file
            snaps[p] = done[p][2] if p in done else dict(writer.restart(p))
        pending.append(lost)
        pending.sort(key=lambda c: c[0])

    def take(w, msg) -> None:
        kind, i, payload = msg
        if kind == "ready":
            w["ready"] = True
        elif kind == "state":
            done[i] = payload
            if i in starts:
                snaps[i] = payload[2]
            if w["chain"] is not None and i == w["chain"][-1]:
                w["chain"] = None
        elif kind == "failed":
            name, message, blob = payload
            failed[i] = (name, message, pickle.loads(blob) if blob is not None else None)
            w["chain"] = None

    def hand_out() -> None:
        for w in workers:
            if w["chain"] is None and not w["gone"]:
                ready = [c for c in pending if parent_ready(c) and c[0] < first_failure()]
                if not ready:
                    return
                c = ready[0]
                pending.remove(c)
                w["chain"] = c
                w["inbox"].put((c, parent_snap(c)))

    def drain(block: bool) -> None:
        timeout = WAIT_S if block else 0.0
        while True:
            conns = {w["conn"]: w for w in workers if not w["gone"]}
            if not conns:
                return
            ready = multiprocessing.connection.wait(list(conns), timeout=timeout)
            if not ready:
                return
            for conn in ready:
                w = conns[conn]
                try:
                    blob = conn.recv_bytes()
                except (EOFError, OSError):  # the worker ended; a message cut short ends here too
                    gone(w)
                    continue
                take(w, pickle.loads(blob))
            timeout = 0.0

    def record_failure_and_raise() -> None:
        i = state["next"]
        name, message, exc = failed[i]
        record_failure(writer, i, specs[i].name, name, message)
        raise exc if exc is not None else RuntimeError(f"{name}: {message}")

    mine = todo[0]
    try:
        for _ in range(min(jobs, len(todo)) - 1):
            inbox = ctx.Queue()
            inbox.cancel_join_thread()  # a job left unread by a worker that ended must not hold this process
            reader, sender = ctx.Pipe(duplex=False)
            p = ctx.Process(target=_worker, args=(setup, setup_args, runtime_of_this_process(), inbox, sender),
                            daemon=True)
            with _sigint_ignored():  # the worker starts with Ctrl-C ignored: this process handles it
                p.start()
            sender.close()  # the write end lives in the worker alone, so its end is an EOF here
            workers.append({"process": p, "inbox": inbox, "conn": reader, "chain": None, "ready": False,
                            "gone": False})
        if parents[mine[0]] >= 0:  # a resumed run: this process's first chain starts from a state in the file
            solver.restore(unflatten_snapshot(parent_snap(mine)))
        while True:
            hand_out()
            drain(block=False)
            if flush() or state["next"] == len(specs):
                return state["written"]
            if state["next"] in failed:
                record_failure_and_raise()
            if mine is None:  # this process is free: take the next chain that can start, or wait
                ready = [c for c in pending if parent_ready(c) and c[0] < first_failure()]
                if ready:
                    mine = ready[0]
                    pending.remove(mine)
                    snap = parent_snap(mine)
                    if snap is not None:
                        solver.restore(unflatten_snapshot(snap))
                    continue
                busy = [w["chain"] for w in workers if w["chain"] is not None]
                if not busy and state["next"] not in done:
                    raise RuntimeError(f"state {state['next']} ({specs[state['next']].name}): no process can solve "
                                       "it (its parent was not solved)")
                if progress is not None and busy:
                    progress.set_postfix_str("; ".join(f"{specs[c[0]].name} .. {specs[c[-1]].name} in a worker"
                                                       for c in busy))
                drain(block=True)
                continue
            i = mine[0]
            if i >= first_failure():  # a state after a failed one is never solved
                mine = None
                continue
            try:
                res = solver.solve_step(specs[i].load_step(), monitor=step_monitor(progress, specs[i].name))
                attrs, datasets = record(i, res, solver)
            except Exception as exc:
                failed[i] = (type(exc).__name__, str(exc), exc)
                mine = None
                continue
            snap = solver.snapshot()
            restart = flatten_snapshot(snap) if i in set(parents) else None
            done[i] = (attrs, datasets, restart)
            if i in starts:
                snaps[i] = restart
            mine = mine[1:] or None
    except KeyboardInterrupt:
        drain(block=False)  # what the workers finished is kept where it comes next
        failed.clear()
        flush()
        raise
    finally:
        for w in workers:
            if not w["gone"]:
                try:
                    w["inbox"].put(None)
                except Exception:
                    pass
        for w in workers:
            w["process"].join(timeout=2.0)
            if w["process"].is_alive():
                w["process"].terminate()
                w["process"].join(timeout=2.0)
            w["conn"].close()


class _sigint_ignored:
    """Ctrl-C ignored while a worker is started (it inherits that, even before its own code
    runs); left as it is where this is not the main thread, which cannot set signal handlers."""

    def __enter__(self):
        try:
            self.old = signal.signal(signal.SIGINT, signal.SIG_IGN)
        except ValueError:
            self.old = None

    def __exit__(self, *exc):
        if self.old is not None:
            signal.signal(signal.SIGINT, self.old)
