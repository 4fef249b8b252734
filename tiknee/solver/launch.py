"""Whether a kernel's loop runs on one thread: small loops on the CPU backend.

Taichi's CPU backend starts a parallel loop through its thread pool, and on this project's
2-core machine that start costs about 100 us whatever the loop's size (measured: a loop adding 1
to 200 vectors took 100-150 us parallel and 20-30 us serialised; to 20 000 vectors 130-170 us and
45-70 us). The knee has parts of 150 elements and contact passes of a few thousand nodes, about 40
loops per increment, so for them the start costs more than the work.

Each per-increment kernel therefore takes a ``serial: ti.template()`` argument (two compiled
variants) and its launcher passes :func:`serial_loop`: true where one thread finishes the loop
before the parallel start plus the parallel work would, ``W (1 - 1/T) < PARALLEL_START_NS`` for a
single-thread work W = ``n_items * ns_per_item`` and T threads, each kernel's cost per item
stated where it launches (the element costs come from ``scenarios/bench_elements.py``, the
others are estimates: an error only moves loops near the crossover).
A loop's iterations are independent and its sums run in a fixed order,
so each variant repeats bitwise run to run and the two agree to rounding: not always bitwise, since
Taichi compiles with fast math and LLVM may order a variant's operations differently (the H8R
transversely isotropic kernel: 4e-16 of its forces; the 1 mm knee's 31 states moved by at most
2e-13 mm when its menisci changed variant). The choice depends on the loop sizes and the thread
count, so a machine with another core count may pick other variants. On CUDA every loop stays
parallel.

Measured on the 1 mm knee (``scenarios/profile_knee.py --loops auto|parallel``, alternating runs
on this noisy shared machine): 6-12 % less time per increment in three pairs of runs, -1 % in a
fourth; Taichi's kernel profiler counted 6-9 % less device time in kernels.

``LOOPS`` ("auto", "parallel" or "serial"; environment variable ``TIKNEE_LOOPS``) overrides the
choice for benchmarks (``scenarios/profile_knee.py --loops``); it is read when a model is built.
"""

import os

import taichi as ti

PARALLEL_START_NS = 100_000.0  # what a parallel loop's start costs on the CPU backend (above)
LOOPS = os.environ.get("TIKNEE_LOOPS", "auto")


def on_cpu() -> bool:
    return ti.lang.impl.current_cfg().arch in (ti.x64, ti.arm64)


def serial_loop(n_items: int, ns_per_item: float) -> bool:
    """True where a loop of ``n_items`` iterations of ``ns_per_item`` each (one thread) should run
    on one thread. Decided when the owner of the loop is built."""
    if LOOPS not in ("auto", "parallel", "serial"):
        raise ValueError(f"TIKNEE_LOOPS = {LOOPS!r}: expected 'auto', 'parallel' or 'serial'")
    if not on_cpu() or LOOPS == "parallel":
        return False
    if LOOPS == "serial":
        return True
    threads = max(1, ti.lang.impl.current_cfg().cpu_max_num_threads)
    return n_items * ns_per_item * (1.0 - 1.0 / threads) < PARALLEL_START_NS
