"""Run against run: which datasets and attrs of two run files differ, bit for bit.

    python -m tiknee.post.runs A/run.h5 B/run.h5

prints the states compared, the number of numeric items and every item that differs (exit status
1 if any does). Timing attrs (``wall_s``) are left out: they measure the machine, not the model.
This is how a change that must not move any number (a refactor, a new file format) is checked on
the main job.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Sequence

import numpy as np

from tiknee.io import RunFile

TIMING_ATTRS = ("wall_s",)
"""State attrs that measure time, not the model."""


def _flatten(tree: dict, prefix: str = "") -> dict:
    out = {}
    for key, value in tree.items():
        name = f"{prefix}/{key}" if prefix else key
        out.update(_flatten(value, name) if isinstance(value, dict) else {name: value})
    return out


def state_differences(a: dict, b: dict, ignore: Sequence[str] = TIMING_ATTRS) -> tuple[list[str], list[str], int]:
    """Items at which two states (``RunFile.state`` dicts) differ, arrays bitwise: (differing,
    in one state only, numeric items compared); ``ignore``'d attrs are left out."""
    fa, fb = _flatten(a), _flatten(b)
    only = [k for k in sorted(set(fa) ^ set(fb)) if k not in ignore]
    diffs, items = [], 0
    for k in sorted(set(fa) & set(fb)):
        if k in ignore:
            continue
        x, y = np.asarray(fa[k]), np.asarray(fb[k])
        if x.dtype.kind not in "biuf" and y.dtype.kind not in "biuf":
            if fa[k] != fb[k]:
                diffs.append(k)
            continue
        items += 1
        if x.shape != y.shape or x.dtype != y.dtype or x.tobytes() != y.tobytes():
            diffs.append(k)
    return diffs, only, items


def compare_runs(a: str | Path, b: str | Path, ignore: Sequence[str] = TIMING_ATTRS) -> dict:
    """Compare the complete states of two run files item by item (arrays bitwise).

    Returns
    -------
    dict
        ``states`` (compared, the common count), ``n_states`` (each file's), ``items`` (numeric
        items compared), ``differences`` (list of ``"state/item"``), ``only_in`` (items one file
        has and the other not).
    """
    diffs, only, items = [], [], 0
    with RunFile(a) as ra, RunFile(b) as rb:
        n = min(ra.n_states, rb.n_states)
        for i in range(n):
            d, o, k = state_differences(ra.state(i), rb.state(i), ignore)
            diffs += [f"{i}/{x}" for x in d]
            only += [f"{i}/{x}" for x in o]
            items += k
        return {"states": n, "n_states": (ra.n_states, rb.n_states), "items": items, "differences": diffs,
                "only_in": only}


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tiknee.post.runs", description=__doc__.splitlines()[0])
    parser.add_argument("a", type=Path)
    parser.add_argument("b", type=Path)
    args = parser.parse_args(argv)
    r = compare_runs(args.a, args.b)
    print(f"states compared: {r['states']} (files hold {r['n_states'][0]} and {r['n_states'][1]}); "
          f"numeric items: {r['items']}; differing: {len(r['differences'])}; in one file only: {len(r['only_in'])}")
    for d in r["differences"] + [f"only in one: {o}" for o in r["only_in"]]:
        print(f"  {d}")
    same = not r["differences"] and not r["only_in"] and r["n_states"][0] == r["n_states"][1]
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
