"""Closed-form contact solutions the solver is verified against."""

from __future__ import annotations

import math


def hertz_sphere_on_half_space(force: float, radius: float, E: float, nu: float) -> dict[str, float]:
    """A rigid sphere pressed on an elastic half-space, frictionless (Hertz; Johnson 1985,
    Contact Mechanics, Eqs. 4.22-4.23): E* = E / (1 - nu^2), contact radius
    a = (3 F R / (4 E*))^(1/3), peak pressure p0 = 3 F / (2 pi a^2), approach delta = a^2 / R.

    Parameters in N, mm, MPa; returns ``a`` (mm), ``p0`` (MPa), ``delta`` (mm).
    """
    e_star = E / (1.0 - nu ** 2)
    a = (3.0 * force * radius / (4.0 * e_star)) ** (1.0 / 3.0)
    return {"a": a, "p0": 3.0 * force / (2.0 * math.pi * a ** 2), "delta": a * a / radius}
