"""The Taichi runtime: started once, by the application entry point or a test fixture (never at import)."""

from __future__ import annotations

BACKENDS = ("cpu", "cuda")
"""Taichi backends a run may ask for."""

PRECISIONS = ("f64", "f32")
"""Floating-point precisions a run may ask for."""


class BackendError(RuntimeError):
    """The Taichi backend asked for is not the one that started (Taichi falls back to the CPU)."""


def init_taichi(backend: str, precision: str = "f64", **options) -> str:
    """Initialise Taichi once, at the application entry point (never at import time), and return
    the architecture that runs (``"x64"``, ``"arm64"``, ``"cuda"``); ``options`` go to ``ti.init``
    (e.g. ``kernel_profiler=True``, ``log_level``).

    Taichi starts on the CPU, with only a warning, when the arch asked for is missing; that would
    run a ``--backend cuda`` job on the CPU and record it as CUDA, so it raises
    :class:`BackendError` instead.
    """
    import taichi as ti

    archs = {"cpu": ti.cpu, "cuda": ti.cuda}
    if backend not in BACKENDS:
        raise ValueError(f"backend {backend!r}: expected one of {list(BACKENDS)}")
    if precision not in PRECISIONS:
        raise ValueError(f"precision {precision!r}: expected one of {list(PRECISIONS)}")
    options.setdefault("log_level", ti.WARN)
    unwrapped_source_positions()
    ti.init(arch=archs[backend], default_fp=ti.f64 if precision == "f64" else ti.f32, **options)
    running = ti.cfg.arch
    if backend == "cuda" and running != ti.cuda:
        raise BackendError(f"backend 'cuda' was asked for, but Taichi started on {running.name}: it found no usable "
                           "CUDA device or driver and fell back to the CPU. Run on a machine with an NVIDIA GPU and "
                           "its driver, or with --backend cpu.")
    return running.name


class _Unwrapped:
    """TextWrapper's interface for Taichi's source positions, each line kept whole."""

    def __init__(self, width: int = 80):
        pass

    @staticmethod
    def wrap(text: str) -> list[str]:
        return [text] if text.strip() else []


def unwrapped_source_positions() -> None:
    """Taichi's source positions without wrapping their lines at 80 columns.

    While it turns a kernel's Python into its IR, Taichi writes a position for every expression
    and statement, the file, line and the source line with a caret line under it, in case the
    compiler later reports an error there. It wraps both lines with ``textwrap.TextWrapper``,
    which is most of the Python side of that transformation, and Taichi runs it on every process
    start, its offline cache notwithstanding (docs/benchmarks.md). The positions keep their file,
    line and text, unwrapped. An error message is the only thing that reads them; the compiled
    kernels are the same. Applied by :func:`init_taichi` (and the tests' fixture); where Taichi's
    internals differ from 1.7's, nothing is changed.
    """
    try:
        from taichi.lang.ast import ast_transformer_utils as atu
    except ImportError:
        return
    if hasattr(atu, "TextWrapper"):
        atu.TextWrapper = _Unwrapped
