"""Taichi on the CPU backend in float64 for every verification test (one runtime per session)."""

import pytest
import taichi as ti


@pytest.fixture(scope="session", autouse=True)
def taichi_cpu_f64():
    ti.init(arch=ti.cpu, default_fp=ti.f64, random_seed=0, log_level=ti.WARN)
    yield


def pytest_configure(config):
    """Scenario scripts live in scenarios/ (not a package); tests import their build() functions."""
    import pathlib
    import sys
    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent / "scenarios"))
