"""Crash safety of ``tiknee run``: kill -9 at random moments, resume, compare bit for bit.

A coarse sweep is run once without interruption (the reference). Then the same sweep is started
and killed with SIGKILL again and again, each process resuming the run file the last one left:
half of the kills at a random moment of the process' life (import, build, solve), half while a
state is being written (the n-th time, n drawn among the states still to come, that the
writer's ``run.h5.part`` file appears beside the run file). After every
kill the run file must open, hold at least the states it held before that process started, and
those states must equal the reference's. A last ``--resume`` finishes the run, and every dataset
and every state attr but the timings (``wall_s``; the ``build_s`` root attr) must equal the
reference's bit for bit.

A full disk is tried too, where a small file system can be mounted here (tmpfs; root only): the
run is started in a folder whose file system fills up during the sweep. The write must fail
with one line that says so, exit status 1, and the states finished before it must stay
readable.

    python scenarios/crash_harness.py --kills 20 --out output/crash_harness

writes ``OUT/crash_harness.json`` and prints a table; ``docs/crash_safety.md`` has the result.
"""

from __future__ import annotations

import argparse
import json
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

from tiknee.post.runs import state_differences

ROOT = Path(__file__).resolve().parents[1]
ELEMENT_SIZE = 3.0
MOMENTS = "0,3,6,-3,-6"


def command(out: Path, resume: bool, element_size: float = ELEMENT_SIZE, moments: str = MOMENTS) -> list[str]:
    cmd = [sys.executable, "-m", "tiknee.cli", "run", "mootanah2014", "--element-size", str(element_size),
           "--moments", moments, "--out", str(out), "--quiet"]
    return cmd + (["--resume"] if resume else [])


def read_states(path: Path) -> list[dict]:
    """Every complete state of a run file, restart arrays left out (they are dropped as the run goes on)."""
    from tiknee.io import RunFile

    with RunFile(path) as run:
        return [run.state(i) for i in range(run.n_states)]


def differences(a: dict, b: dict) -> list[str]:
    """Keys at which two states differ (bitwise for arrays), timing attrs left out."""
    diffs, only, _ = state_differences(a, b)
    return sorted(diffs + only)


def _kill_when(proc: subprocess.Popen, part: Path, nth_write: int | None, delay: float) -> str:
    """Kill ``proc`` with SIGKILL after ``delay`` s or, with ``nth_write``, while it writes its
    ``nth_write``-th state (the ``nth_write``-th time the writer's ``.part`` file appears beside
    an existing run file); returns when it was killed ("exited" if it ended first)."""
    start, seen, present = time.perf_counter(), 0, False
    h5 = part.with_suffix("")
    while proc.poll() is None:
        now = time.perf_counter() - start
        if nth_write is not None:
            there = part.exists() and h5.exists()
            if there and not present:
                seen += 1
                if seen >= nth_write:
                    proc.send_signal(signal.SIGKILL)
                    proc.wait()
                    return f"in write {seen}"
            present = there
            time.sleep(0.0002)
        else:
            if now >= delay:
                proc.send_signal(signal.SIGKILL)
                proc.wait()
                return f"at {now:.1f} s"
            time.sleep(0.01)
    return "exited"


def harness(out: Path, kills: int, seed: int, element_size: float = ELEMENT_SIZE, moments: str = MOMENTS) -> dict:
    """Run the reference, then processes until ``kills`` of them were killed (one that finishes
    first does not count, and the run starts over), then a final resume; returns the record."""
    rng = random.Random(seed)
    if out.exists():
        shutil.rmtree(out)
    ref_dir, run_dir = out / "reference", out / "killed"
    t0 = time.perf_counter()
    proc = subprocess.run(command(ref_dir, False, element_size, moments), capture_output=True, text=True, cwd=ROOT)
    if proc.returncode != 0:
        raise RuntimeError(f"the reference run failed: {proc.stderr.strip()}")
    ref_s = time.perf_counter() - t0
    reference = read_states(ref_dir / "run.h5")
    h5, part = run_dir / "run.h5", run_dir / "run.h5.part"
    record = {"element_size": element_size, "moments": moments, "seed": seed, "reference_s": ref_s, "kills": []}
    k = 0
    while sum(r["killed"] != "exited" for r in record["kills"]) < kills and k < 3 * kills:
        held = len(read_states(h5)) if h5.exists() else 0
        at_write = k % 2 == 1
        delay = rng.uniform(0.5, ref_s)
        nth = rng.randint(1, len(reference) - held) if at_write else None
        p = subprocess.Popen(command(run_dir, h5.exists(), element_size, moments), stdout=subprocess.DEVNULL,
                             stderr=subprocess.PIPE, cwd=ROOT)
        when = _kill_when(p, part, nth, delay)
        err = p.stderr.read().decode() if p.stderr else ""
        opens, states, diff = True, [], []
        if h5.exists():
            try:
                states = read_states(h5)
            except Exception as exc:  # the harness reports any failure to open as a broken file
                opens, err = False, f"{type(exc).__name__}: {exc}"
        diff = [d for i, s in enumerate(states) for d in (f"{i}:{x}" for x in differences(reference[i], s))]
        row = {"kill": k + 1, "target": "write" if at_write else "random", "killed": when,
               "states_before": held, "states_after": len(states), "opens": opens,
               "lost_states": max(0, held - len(states)), "differences": diff[:5],
               "part_left": part.exists(), "exit": p.returncode,
               "stderr": err.strip()[-300:] if when == "exited" else ""}
        record["kills"].append(row)
        print(f"kill {k + 1:2d} ({row['target']:6s}, {when:>20s}): states {held} -> {len(states)}, "
              f"opens {opens}, lost {row['lost_states']}, differing {len(diff)}", flush=True)
        if len(states) == len(reference):  # finished before a kill: start over so later kills still hit a run
            shutil.rmtree(run_dir)
        k += 1
    final = subprocess.run(command(run_dir, h5.exists(), element_size, moments), capture_output=True, text=True,
                           cwd=ROOT)
    states = read_states(h5)
    diff = [d for i, s in enumerate(states) for d in (f"{i}:{x}" for x in differences(reference[i], s))]
    record["final"] = {"exit": final.returncode, "states": len(states), "planned": len(reference),
                       "differences": diff, "stderr": final.stderr.strip()[-300:]}
    record["killed"] = sum(r["killed"] != "exited" for r in record["kills"])
    record["ok"] = bool(final.returncode == 0 and len(states) == len(reference) and not diff
                        and all(r["opens"] and r["lost_states"] == 0 and not r["differences"] for r in record["kills"]))
    return record


def full_disk(out: Path, size_kib: int = 1536, element_size: float = ELEMENT_SIZE, moments: str = MOMENTS) -> dict:
    """The sweep into a tmpfs of ``size_kib``: the write that does not fit must fail cleanly."""
    mount = out / "small_fs"
    mount.mkdir(parents=True, exist_ok=True)
    made = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size_kib}k", "tmpfs", str(mount)],
                          capture_output=True, text=True)
    if made.returncode != 0:
        return {"skipped": f"no small file system could be mounted here: {made.stderr.strip()}"}
    try:
        proc = subprocess.run(command(mount / "run", False, element_size, moments), capture_output=True, text=True,
                              cwd=ROOT)
        h5 = mount / "run" / "run.h5"
        states = read_states(h5) if h5.exists() else []
        return {"size_kib": size_kib, "exit": proc.returncode, "stderr": proc.stderr.strip().splitlines()[-1:],
                "states_kept": len(states), "part_left": (mount / "run" / "run.h5.part").exists()}
    finally:
        subprocess.run(["umount", str(mount)], capture_output=True)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--kills", type=int, default=20)
    p.add_argument("--seed", type=int, default=2026)
    p.add_argument("--out", type=Path, default=Path("output/crash_harness"))
    args = p.parse_args(argv)
    record = harness(args.out, args.kills, args.seed)
    # a file system with room for the reference's finished file but not for a run's restart
    # arrays and the new copy of the file a state's write makes beside it
    size = (args.out / "reference" / "run.h5").stat().st_size
    record["full_disk"] = full_disk(args.out, size_kib=int(1.6 * size / 1024))
    print(f"final resume: exit {record['final']['exit']}, {record['final']['states']} of "
          f"{record['final']['planned']} states, {len(record['final']['differences'])} differing from the reference")
    print(f"full disk: {record['full_disk']}")
    print("OK" if record["ok"] else "FAILED")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "crash_harness.json").write_text(json.dumps(record, indent=2) + "\n")
    return 0 if record["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
