"""Run against run: identical files compare equal item by item, a changed bit is found, and a
timing attr is not a difference."""

from __future__ import annotations

import h5py
import numpy as np

from test_cli import write_run
from tiknee.post.runs import compare_runs, main


def test_identical_runs_differ_nowhere_and_one_changed_value_is_named(tmp_path):
    a = write_run(tmp_path / "a" / "run.h5", n_states=3)
    b = write_run(tmp_path / "b" / "run.h5", n_states=3)
    with h5py.File(b, "r+") as f:  # timing is the machine's, not the model's
        f["states/0001"].attrs["wall_s"] = 99.0
    r = compare_runs(a, b)
    assert r["states"] == 3 and r["items"] > 0 and r["differences"] == [] and r["only_in"] == []
    assert main([str(a), str(b)]) == 0
    with h5py.File(b, "r+") as f:
        u = f["states/0002/u"][()]
        u[3, 1] = np.nextafter(u[3, 1], np.inf)  # one unit in the last place
        f["states/0002/u"][...] = u
    r = compare_runs(a, b)
    assert r["differences"] == ["2/u"]
    assert main([str(a), str(b)]) == 1
