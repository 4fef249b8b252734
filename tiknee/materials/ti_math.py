"""Taichi scalar and tensor helpers of the hot stress updates (no division, no library call
where the argument allows)."""

import taichi as ti


@ti.func
def cofactor(F):
    """cof(F) = J F^-T (3x3), without a division: the hot path of the stress update."""
    return ti.Matrix([[F[1, 1] * F[2, 2] - F[1, 2] * F[2, 1], F[1, 2] * F[2, 0] - F[1, 0] * F[2, 2],
                       F[1, 0] * F[2, 1] - F[1, 1] * F[2, 0]],
                      [F[0, 2] * F[2, 1] - F[0, 1] * F[2, 2], F[0, 0] * F[2, 2] - F[0, 2] * F[2, 0],
                       F[0, 1] * F[2, 0] - F[0, 0] * F[2, 1]],
                      [F[0, 1] * F[1, 2] - F[0, 2] * F[1, 1], F[0, 2] * F[1, 0] - F[0, 0] * F[1, 2],
                       F[0, 0] * F[1, 1] - F[0, 1] * F[1, 0]]])


# |J - 1| below which inv_cbrt takes its polynomial path (see there)
INV_CBRT_POLY = 0.2


@ti.func
def inv_cbrt(J):
    """J^(-1/3) for J > 0; for J <= 0 what pow gives (inf at 0, NaN below).

    Near J = 1, where soft tissue stays, without pow, a library call: replacing it, with the
    stress regrouped to need no division, cut the one-thread T4 neo-Hookean force kernel's time
    by about a fifth (109 -> 86 ns per element at 1e5 elements, scenarios/bench_kernel_ab.py;
    the St Venant-Kirchhoff control 70 -> 71 ns).

    For |J - 1| < INV_CBRT_POLY: the Taylor polynomial of degree 4 about J = 1 (relative error
    below 4.5e-5 there), then two Newton steps y += y (1 - J y^3) / 3, each squaring the error;
    measured against 80-bit arithmetic on 1e6 J in that range, float64: within 2.0e-16 relative
    (under one unit in the last place; pow: 1.3e-16). Elsewhere pow.
    """
    d = J - 1.0
    y = 0.0
    if ti.abs(d) < INV_CBRT_POLY:
        y = 1.0 + d * (-1.0 / 3.0 + d * (2.0 / 9.0 + d * (-14.0 / 81.0 + d * (35.0 / 243.0))))
        for _ in ti.static(range(2)):
            y += y * (1.0 - J * (y * y * y)) * (1.0 / 3.0)
    else:
        y = ti.pow(J, -1.0 / 3.0)
    return y
