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


# -- prepared launches -------------------------------------------------------------------------
# Taichi's own launch of a kernel (``Kernel.__call__``) converts and checks every argument in
# Python on every call and builds a new launch context: a 5-argument kernel over 100 items took
# 44 us a call on this machine, and 8 us through a prepared context (measured one after the
# other in one process, 20 000 calls each). An increment launches about 40 kernels, so Taichi's
# path cost about 1.5 ms of an increment of the 3 mm knee. A :func:`kernel` keeps, per distinct
# set of array identities and template values, the compiled kernel and a launch context; each
# call sets the arguments into that context (the arrays too: Taichi's CPU launcher replaces an
# array's allocation in the context by its address during the launch, so a context launched a
# second time without them would pass the allocation record's address as the array's) and
# launches it. It is the same compiled code on the same data, so the results are bitwise those
# of Taichi's own launch (tested). Kernels that return values, and arguments of other kinds,
# take Taichi's path, and so does every kernel on CUDA: there Taichi's launcher replaces the
# context's argument buffer by a device copy that it frees after the launch, and does not put the
# host buffer back, so a context cannot be launched twice (read in Taichi's CUDA kernel launcher;
# no GPU has been lent to test it). ``LAUNCH = "taichi"`` (environment variable
# ``TIKNEE_LAUNCH``) turns the prepared path off, for comparisons.

LAUNCH = os.environ.get("TIKNEE_LAUNCH", "prepared")
_CACHED_CONTEXTS = 16  # per kernel: the models and contact grids in use at once, with room


class _Prepared:
    """One kernel's launch contexts, keyed by the identities of its array arguments and the values
    of its template arguments (a weak reference per array: a context is never used once one of
    its arrays is gone, even if another array takes its id)."""

    __slots__ = ("kernel", "primal", "kinds", "arrays", "entries", "ok", "_ndarray")

    def __init__(self, kernel):
        from taichi.lang import _ndarray
        from taichi.types import primitive_types
        from taichi.lang.util import cook_dtype
        from taichi.types import ndarray_type
        from taichi.types.annotations import template
        from taichi.types.utils import is_signed

        self.kernel = kernel
        self.primal = kernel._primal
        self.entries: dict = {}
        kinds = []  # per argument: "array", "template", "float", "int" (anything else: Taichi's path)
        for arg in self.primal.arguments:
            a = arg.annotation
            if isinstance(a, template):
                kinds.append("template")
            elif isinstance(a, ndarray_type.NdarrayType):
                kinds.append("array")
            elif id(a) in primitive_types.real_type_ids:
                kinds.append("float")
            elif id(a) in primitive_types.integer_type_ids and is_signed(cook_dtype(a)):
                kinds.append("int")
            else:
                kinds.append(None)
        self.kinds = tuple(kinds)
        self.arrays = tuple(i for i, k in enumerate(kinds) if k == "array")
        self.ok = None not in kinds and self.primal.return_type is None
        self._ndarray = _ndarray.Ndarray

    def __call__(self, *args):
        if not self.ok or LAUNCH != "prepared" or len(args) != len(self.kinds):
            return self.kernel(*args)
        key = []
        for kind, v in zip(self.kinds, args):
            if kind == "array":
                if not isinstance(v, self._ndarray) or v.grad is not None:
                    return self.kernel(*args)
                key.append(id(v))
            elif kind == "template":
                if type(v) not in (bool, int):
                    return self.kernel(*args)
                key.append(v)
        key = tuple(key)
        entry = self.entries.get(key)
        if entry is not None:
            for ref, i in zip(entry[0], self.arrays):
                if ref() is not args[i]:
                    entry = None
                    break
        if entry is None:
            if not on_cpu():  # CUDA: Taichi's path (above)
                return self.kernel(*args)
            entry = self._prepare(key, args)
        refs, ctx, arrays, setters, launch, data = entry
        for slot, i in arrays:  # every launch: the CPU launcher turns the bound allocation into a raw pointer
            ctx.set_arg_ndarray(slot, args[i].arr)
        for set_arg, i, slot in setters:
            set_arg(slot, args[i])
        launch(data, ctx)

    def _prepare(self, key, args):
        import weakref

        from taichi.lang import impl

        compiled = self.primal.ensure_compiled(*args)
        t_kernel = self.primal.compiled_kernels[compiled]
        ctx = t_kernel.make_launch_context()
        setters, arrays, refs, j = [], [], [], 0
        for i, (kind, v) in enumerate(zip(self.kinds, args)):
            if kind == "template":
                continue
            if kind == "array":
                arrays.append(((j,), i))
                refs.append(weakref.ref(v))
            elif kind == "float":
                setters.append((lambda s, x, c=ctx: c.set_arg_float(s, float(x)), i, (j,)))
            else:
                setters.append((lambda s, x, c=ctx: c.set_arg_int(s, int(x)), i, (j,)))
            j += 1
        prog = impl.get_runtime().prog
        data = prog.compile_kernel(prog.config(), prog.get_device_caps(), t_kernel)
        entry = (tuple(refs), ctx, tuple(arrays), tuple(setters), prog.launch_kernel, data)
        live = {k: e for k, e in self.entries.items() if all(r() is not None for r in e[0])}
        while len(live) >= _CACHED_CONTEXTS:
            live.pop(next(iter(live)))
        live[key] = entry
        self.entries = live
        return entry


def kernel(func):
    """``ti.kernel(func)`` launched through a prepared context (above); called as the kernel is."""
    prepared = _Prepared(ti.kernel(func))
    wrapper = lambda *args: prepared(*args)  # noqa: E731
    wrapper.__name__ = wrapper.__qualname__ = func.__name__
    wrapper.__doc__ = func.__doc__
    wrapper.prepared = prepared
    return wrapper
