"""Argument checks shared by the material dataclasses; errors name the field, value and expectation."""

from __future__ import annotations

import math


def require_positive(owner: str, **values: float) -> None:
    """Raise ValueError unless every value is finite and > 0."""
    for name, value in values.items():
        if not (math.isfinite(value) and value > 0.0):
            raise ValueError(f"{owner}.{name} = {value!r}: expected a finite value > 0")


def require_poisson(owner: str, name: str, value: float, upper: float = 0.5) -> None:
    """Raise ValueError unless -1 < value < upper (the bounds of a stable isotropic solid)."""
    if not (math.isfinite(value) and -1.0 < value < upper):
        raise ValueError(f"{owner}.{name} = {value!r}: expected -1 < {name} < {upper}")
