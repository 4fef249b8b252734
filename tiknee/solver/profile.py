"""Wall time per phase of a run: where the time of a solve goes.

A :class:`PhaseTimer` given to :class:`~tiknee.solver.Solver` (``Solver(model, timer=t)``) times
each physics term of an increment and each convergence check, and ``run_sweep(..., timer=t)`` adds
the model build, the outputs and the run-file writes. Each timed call ends with ``ti.sync()``, so
that on an asynchronous backend (CUDA) a phase is charged with its own kernels; on the CPU backend
kernels run synchronously and the sync costs next to nothing. The first call of each phase is kept
apart from the others: it includes Taichi's compilation of the kernels it launches.

What no phase covers (the Python loop itself, the load-ramp arithmetic, the progress bar) is the
difference between the run's wall time and the sum of the phases, reported as "other".
"""

from __future__ import annotations

import time
from contextlib import contextmanager

import taichi as ti


class PhaseTimer:
    """Accumulated wall time per named phase.

    Attributes
    ----------
    calls, total_s, first_s : dict[str, int | float]
        Per phase: number of calls, total seconds, and seconds of the first call.
    """

    def __init__(self, sync: bool = True):
        self.sync = sync
        self.calls: dict[str, int] = {}
        self.total_s: dict[str, float] = {}
        self.first_s: dict[str, float] = {}

    def add(self, name: str, seconds: float) -> None:
        if name not in self.calls:
            self.calls[name], self.total_s[name], self.first_s[name] = 0, 0.0, seconds
        self.calls[name] += 1
        self.total_s[name] += seconds

    def wrap(self, name: str, fn):
        """``fn`` timed as phase ``name``."""
        def timed(*args, **kwargs):
            t0 = time.perf_counter()
            out = fn(*args, **kwargs)
            if self.sync:
                ti.sync()
            self.add(name, time.perf_counter() - t0)
            return out
        timed.__wrapped__ = fn
        return timed

    @contextmanager
    def phase(self, name: str):
        """``with timer.phase(name): ...`` times the block as phase ``name``."""
        t0 = time.perf_counter()
        try:
            yield
        finally:
            if self.sync:
                ti.sync()
            self.add(name, time.perf_counter() - t0)

    def rows(self, wall_s: float) -> list[dict]:
        """Phases by total time, largest first, then "other" (wall time no phase covers).

        Each row: phase, calls, total_s, first_s (the first call: compilation included), later_s
        (the other calls), us_per_call (of the later calls), share (total over wall time).
        """
        rows = []
        for name in sorted(self.total_s, key=self.total_s.get, reverse=True):
            n, tot, first = self.calls[name], self.total_s[name], self.first_s[name]
            later = tot - first
            rows.append({"phase": name, "calls": n, "total_s": tot, "first_s": first, "later_s": later,
                         "us_per_call": 1e6 * later / (n - 1) if n > 1 else 1e6 * first,
                         "share": tot / wall_s if wall_s > 0 else 0.0})
        other = wall_s - sum(self.total_s.values())
        rows.append({"phase": "other (Python loop, progress, untimed host work)", "calls": 0, "total_s": other,
                     "first_s": 0.0, "later_s": other, "us_per_call": 0.0,
                     "share": other / wall_s if wall_s > 0 else 0.0})
        return rows

    def table(self, wall_s: float) -> str:
        """The rows as a fixed-width text table."""
        head = f"{'phase':58s} {'calls':>8s} {'total s':>9s} {'share':>6s} {'first s':>8s} {'ms/call':>9s}"
        lines = [head, "-" * len(head)]
        for r in self.rows(wall_s):
            lines.append(f"{r['phase'][:58]:58s} {r['calls']:8d} {r['total_s']:9.2f} {100 * r['share']:5.1f}% "
                         f"{r['first_s']:8.3f} {r['us_per_call'] / 1e3:9.3f}")
        lines.append(f"{'wall time':58s} {'':8s} {wall_s:9.2f} {100.0:5.1f}%")
        return "\n".join(lines)
