"""Kernel argument types: Taichi ndarrays, so that each kernel compiles once per process (and is
reused by the offline cache across processes) whatever model it runs on. Fields passed as
templates would recompile every kernel for every new model."""

import taichi as ti

# The element dtype is left to the array passed in: Taichi then compiles one instance per dtype
# (f32 or f64, fixed by ti.init's default_fp), whereas a dtype written here would be frozen at
# import time, before ti.init. The names say what each argument holds.
VEC3 = ti.types.ndarray(ndim=1)
VEC6 = ti.types.ndarray(ndim=1)
MAT3 = ti.types.ndarray(ndim=1)
MAT3_2D = ti.types.ndarray(ndim=2)
REAL = ti.types.ndarray(ndim=1)
REAL_2D = ti.types.ndarray(ndim=2)
INT = ti.types.ndarray(ndim=1)
INT_2D = ti.types.ndarray(ndim=2)

def as_real(values):
    """NumPy values in the runtime's float precision (ti.init's default_fp), so that uploads to
    float32 arrays are explicit casts rather than lossy assignments Taichi warns about."""
    import numpy as np
    fp = ti.lang.impl.get_runtime().default_fp
    return np.ascontiguousarray(values, dtype=np.float32 if fp == ti.f32 else np.float64)


def vec3_array(values) -> "ti.Ndarray":
    """A (n,) vec3 ndarray from a NumPy (n, 3) array."""
    a = ti.Vector.ndarray(3, float, values.shape[0])
    a.from_numpy(as_real(values))
    return a


def real_array(values) -> "ti.Ndarray":
    a = ti.ndarray(float, values.shape)
    a.from_numpy(as_real(values))
    return a


def int_array(values) -> "ti.Ndarray":
    a = ti.ndarray(ti.i32, values.shape)
    a.from_numpy(values.astype("int32"))
    return a


def mat3_array(values) -> "ti.Ndarray":
    """A (...) 3x3-matrix ndarray from a NumPy (..., 3, 3) array."""
    a = ti.Matrix.ndarray(3, 3, float, values.shape[:-2])
    a.from_numpy(as_real(values))
    return a
