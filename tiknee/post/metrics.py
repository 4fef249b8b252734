"""Error measures of Mootanah et al. (2014), Table 5: RMSE, percent full-scale error, normalisation."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike


def _pair(a: ArrayLike, b: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    x = np.asarray(a, dtype=np.float64)
    y = np.asarray(b, dtype=np.float64)
    if x.shape != y.shape or x.ndim != 1 or x.size == 0:
        raise ValueError(f"expected two non-empty 1-D series of one length, got shapes {x.shape} and {y.shape}")
    return x, y


def rmse(a: ArrayLike, b: ArrayLike) -> float:
    """Root-mean-square difference of two series.

    Parameters
    ----------
    a, b
        1-D series of one length (e.g. model and measurement at the same moments).

    Returns
    -------
    float
        sqrt(mean((a - b)^2)), in the series' unit.
    """
    x, y = _pair(a, b)
    return float(np.sqrt(np.mean((x - y) ** 2)))


def fse_percent(a: ArrayLike, b: ArrayLike) -> float:
    """Percent full-scale error: 100 RMSE / the largest value of BOTH series.

    This is the definition that reproduces Mootanah et al. (2014), Table 5 (e.g. medial absolute
    force, FE vs measured: RMSE 138.71 N over a 494 N full scale = 28.08 %).

    Parameters
    ----------
    a, b
        1-D series of one length.

    Returns
    -------
    float
        Full-scale error in percent.

    Raises
    ------
    ValueError
        If the full scale (the larger maximum) is not positive.
    """
    x, y = _pair(a, b)
    scale = max(float(x.max()), float(y.max()))
    if not scale > 0.0:
        raise ValueError(f"full scale max(a, b) = {scale} is not positive; FSE undefined")
    return 100.0 * rmse(x, y) / scale


def normalise_by_max(a: ArrayLike, name: str = "series") -> np.ndarray:
    """A series divided by its own maximum (the paper's normalised columns).

    Parameters
    ----------
    a
        1-D series, e.g. a compartment force over a moment sweep.
    name
        Name of the series, for the error message.

    Returns
    -------
    numpy.ndarray
        a / max(a), float64.

    Raises
    ------
    ValueError
        If the maximum is not positive (an all-zero series), naming the series.
    """
    x = np.asarray(a, dtype=np.float64)
    if x.size == 0:
        raise ValueError(f"{name}: empty series cannot be normalised")
    peak = float(np.max(x))
    if not peak > 0.0:
        raise ValueError(f"{name}: maximum is {peak}; an all-zero (or non-positive) series cannot be normalised "
                         "by its maximum")
    return x / peak
