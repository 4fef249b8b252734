"""Taichi in float64 for every verification test (one runtime per session): the CPU backend, or
the one ``TIKNEE_TEST_BACKEND`` names (``cuda``: ``scenarios/device_check.py`` runs the suite so;
a missing device fails, it never falls back to the CPU)."""

import os

import pytest
import taichi as ti


@pytest.fixture(scope="session", autouse=True)
def taichi_cpu_f64():
    backend = os.environ.get("TIKNEE_TEST_BACKEND", "cpu")
    from tiknee.runtime import unwrapped_source_positions

    unwrapped_source_positions()
    if backend == "cpu":
        ti.init(arch=ti.cpu, default_fp=ti.f64, random_seed=0, log_level=ti.WARN)
    else:
        from tiknee.runtime import init_taichi

        init_taichi(backend, "f64", random_seed=0)
    yield


def pytest_configure(config):
    """Scenario scripts live in scenarios/ (not a package); tests import their build() functions."""
    import pathlib
    import sys
    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent / "scenarios"))
