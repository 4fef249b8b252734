"""What a benchmark run measured and under what load: the code's version and other processes' CPU use.

Used by the ``scenarios/bench_*.py`` scripts, whose timings mean little without the commit they ran
(tiknee may have uncommitted edits: their hash is recorded too) and without knowing whether
other processes shared the cores (CPU time of the whole machine, from Linux ``/proc/stat``, less
this process's and its children's).
"""

import hashlib
import json
import os
import resource
import subprocess
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]  # the checkout holding this tiknee


def _git(root: Path, *args: str) -> str:
    return subprocess.run(["git", *args], cwd=root, capture_output=True, text=True, check=True).stdout


def code_version(root: Path = ROOT) -> dict:
    """commit, tiknee_dirty, and tiknee_diff_sha1: SHA-1 of ``git diff HEAD -- tiknee`` and untracked
    tiknee files, of the checkout at ``root`` (default: this one)."""
    try:
        commit = _git(root, "rev-parse", "HEAD").strip()
        diff = _git(root, "diff", "HEAD", "--", "tiknee")
        untracked = _git(root, "ls-files", "--others", "--exclude-standard", "--", "tiknee").split()
    except (OSError, subprocess.CalledProcessError):
        return {"commit": None, "tiknee_dirty": None, "tiknee_diff_sha1": None}
    h = hashlib.sha1(diff.encode())
    for name in sorted(untracked):
        h.update((root / name).read_bytes())
    dirty = bool(diff or untracked)
    return {"commit": commit, "tiknee_dirty": dirty, "tiknee_diff_sha1": h.hexdigest() if dirty else None}


def _machine_busy_s() -> float | None:
    """CPU seconds all processes have used since boot (user, nice, system, irq, softirq, steal)."""
    try:
        fields = Path("/proc/stat").read_text().splitlines()[0].split()[1:]
    except OSError:
        return None
    user, nice, system, _idle, _iowait, irq, softirq, steal = (int(x) for x in fields[:8])
    return (user + nice + system + irq + softirq + steal) / os.sysconf("SC_CLK_TCK")


def _own_s() -> float:
    self_, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return self_.ru_utime + self_.ru_stime + kids.ru_utime + kids.ru_stime


class OtherLoad:
    """CPU used by other processes between construction and :meth:`report` (Linux; None elsewhere)."""

    def __init__(self):
        self.t0, self.busy0, self.own0 = time.perf_counter(), _machine_busy_s(), _own_s()

    def report(self) -> dict:
        wall = time.perf_counter() - self.t0
        busy = _machine_busy_s()
        if busy is None or self.busy0 is None:
            return {"wall_s": wall, "other_cpu_s": None, "other_cores_mean": None}
        other = max(0.0, (busy - self.busy0) - (_own_s() - self.own0))
        return {"wall_s": wall, "other_cpu_s": other, "other_cores_mean": other / wall if wall > 0 else 0.0}


def write_ab_json(path: Path, meta: dict, roots: list[Path], **parts) -> None:
    """Write an A/B benchmark's JSON: ``meta`` with each checkout's version and the date, then
    ``parts`` (summary, rounds, ...); say where."""
    meta = meta | {"checkouts": [{"root": str(r)} | code_version(r) for r in roots],
                   "date": time.strftime("%Y-%m-%d %H:%M:%S %Z")}
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"meta": meta} | parts, indent=1))
    print(f"wrote {path}")
