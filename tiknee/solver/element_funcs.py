"""Taichi helpers shared by the element kernels."""

import taichi as ti


@ti.func
def param_vector(params: ti.template(), n: ti.template()):
    """The material parameter vector (n,) read from an ndarray."""
    return ti.Vector([params[i] for i in ti.static(range(n))])


@ti.func
def fibre_of(fibre: ti.template(), e, needs_fibre: ti.template()):
    """Element e's unit fibre axis, or a placeholder for isotropic laws (which ignore it)."""
    a = ti.Vector([1.0, 0.0, 0.0])
    if ti.static(needs_fibre):
        a = fibre[e]
    return a
