"""Comparison with Mootanah et al. (2014), Table 5, and the lift-off moment.

States are matched to table rows by moment (within ``tol`` N m). Every normalised series is divided
by its own maximum over the compared moments, and the full-scale error uses the larger maximum of
the two series (:func:`tiknee.post.metrics.fse_percent`); over the full +-15 N m sweep this
reproduces the paper's RMSE and FSE values. The paper's FE model is compared with the measurement
by the same code, over the same moments, so the two columns of a report row are like for like.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from tiknee.data import TABLE5_AXIAL_N, load_table5
from tiknee.post.compartments import CompartmentCurves
from tiknee.post.metrics import fse_percent, normalise_by_max, rmse

MOMENT_TOL_NM = 1e-6
"""Two moments closer than this (N m) are the same load case."""

# (quantity, compartment, CompartmentCurves attribute, Table 5 column stem, unit, with normalised row)
_QUANTITIES = (
    ("force", "medial", "medial_force", "medial_force", "N", True),
    ("force", "lateral", "lateral_force", "lateral_force", "N", True),
    ("peak_pressure", "medial", "medial_peak_pressure", "medial_pressure", "MPa", True),
    ("peak_pressure", "lateral", "lateral_peak_pressure", "lateral_pressure", "MPa", True),
    ("share", "medial", "medial_share", "medial_ratio", "%", False),
    ("share", "lateral", "lateral_share", "lateral_ratio", "%", False),
)


@dataclass(frozen=True)
class ComparisonRow:
    """One quantity compared with the Table 5 measurement.

    Attributes
    ----------
    quantity : str
        "force", "peak_pressure" or "share" (% of medial + lateral force).
    compartment : str
        "medial" or "lateral".
    kind : str
        "absolute" or "normalised" (each series divided by its maximum over the compared moments).
    unit : str
        Unit of ``rmse`` ("N", "MPa", "%", or "-" for normalised rows).
    rmse, fse_percent : float
        The curves under test vs measured.
    paper_rmse, paper_fse_percent : float
        The paper's FE model vs measured, same moments, same code.
    moments : tuple of float
        The moments compared (N m, table order: 15 .. -15).
    vs_paper_rmse, vs_paper_fse_percent : float
        The curves under test vs the paper's FE model (how far from the model they reproduce).
    """

    quantity: str
    compartment: str
    kind: str
    unit: str
    rmse: float
    fse_percent: float
    paper_rmse: float
    paper_fse_percent: float
    moments: tuple[float, ...]
    vs_paper_rmse: float = float("nan")
    vs_paper_fse_percent: float = float("nan")


def _table_column(table: dict[str, np.ndarray], stem: str, source: str) -> np.ndarray:
    if stem == "lateral_ratio":
        return 100.0 - table[f"medial_ratio_{source}"]
    return table[f"{stem}_{source}"]


def table5_curves(source: str) -> CompartmentCurves:
    """Table 5 as compartment curves.

    Parameters
    ----------
    source
        "exp" (in vitro measurement) or "fe" (the paper's FE model).

    Returns
    -------
    CompartmentCurves
        31 entries, moment 15 .. -15 N m; the medial share is the table's ratio column.
    """
    if source not in ("exp", "fe"):
        raise ValueError(f"source {source!r}: expected 'exp' or 'fe'")
    t = load_table5()
    m = t["moment_Nm"]
    return CompartmentCurves(
        moment_Nm=m,
        axial_N=np.full_like(m, TABLE5_AXIAL_N),
        medial_force=t[f"medial_force_{source}"],
        lateral_force=t[f"lateral_force_{source}"],
        medial_peak_pressure=t[f"medial_pressure_{source}"],
        lateral_peak_pressure=t[f"lateral_pressure_{source}"],
        medial_share=t[f"medial_ratio_{source}"],
        label={"exp": "Mootanah 2014 measured", "fe": "Mootanah 2014 FE"}[source],
    )


def match_moments(
    moments: ArrayLike, table_moments: ArrayLike, tol: float = MOMENT_TOL_NM
) -> tuple[np.ndarray, np.ndarray, list[float]]:
    """Pair states with table rows by moment.

    Parameters
    ----------
    moments
        (s,) moments of the states, N m.
    table_moments
        (r,) moments of the table rows, N m.
    tol
        Matching tolerance, N m.

    Returns
    -------
    state_pos, table_pos : (c,) int64
        Matched positions, in table order.
    missing : list of float
        Table moments with no state.

    Raises
    ------
    ValueError
        If several states share one table moment (names the moment and the positions).
    """
    m = np.asarray(moments, dtype=np.float64)
    state_pos: list[int] = []
    table_pos: list[int] = []
    missing: list[float] = []
    for j, tm in enumerate(np.asarray(table_moments, dtype=np.float64)):
        hits = np.flatnonzero(np.abs(m - tm) <= tol)
        if hits.size > 1:
            raise ValueError(f"moment {tm:g} N m matches several states (positions {hits.tolist()}); "
                             "keep one per moment")
        if hits.size == 0:
            missing.append(float(tm))
        else:
            state_pos.append(int(hits[0]))
            table_pos.append(j)
    return np.asarray(state_pos, dtype=np.int64), np.asarray(table_pos, dtype=np.int64), missing


def compare_with_table5(
    curves: CompartmentCurves, *, require_all: bool = True, tol: float = MOMENT_TOL_NM
) -> list[ComparisonRow]:
    """RMSE and FSE of the curves vs the Table 5 measurement, beside the paper's FE vs measurement,
    and of the curves vs the paper's FE.

    Parameters
    ----------
    curves
        Compartment curves (e.g. from :func:`tiknee.post.compartment_curves`); moments not in the
        table are ignored.
    require_all
        Demand a state for every table moment; otherwise compare over the common moments.
    tol
        Moment matching tolerance, N m.

    Returns
    -------
    list of ComparisonRow
        Force and peak pressure (absolute, normalised) and share, per compartment.

    Raises
    ------
    ValueError
        If table moments are missing and ``require_all`` (lists them), if no moment is common, or
        if a normalised series is all zero over the compared moments (names it).
    """
    table = load_table5()
    s_pos, t_pos, missing = match_moments(curves.moment_Nm, table["moment_Nm"], tol)
    if missing and require_all:
        raise ValueError(f"{curves.label}: no state for Table 5 moments {[f'{m:g}' for m in missing]} N m")
    if s_pos.size == 0:
        raise ValueError(f"{curves.label}: no state at any Table 5 moment (moments {curves.moment_Nm.tolist()})")
    moments = tuple(float(x) for x in table["moment_Nm"][t_pos])
    rows = []
    for quantity, compartment, attr, stem, unit, with_norm in _QUANTITIES:
        model = np.asarray(getattr(curves, attr))[s_pos]
        exp = _table_column(table, stem, "exp")[t_pos]
        fe = _table_column(table, stem, "fe")[t_pos]
        kinds = [("absolute", model, exp, fe, unit)]
        if with_norm:
            where = f"over moments {[f'{m:g}' for m in moments]}"
            kinds.append((
                "normalised",
                normalise_by_max(model, f"{curves.label} {attr} {where}"),
                normalise_by_max(exp, f"measured {stem} {where}"),
                normalise_by_max(fe, f"paper FE {stem} {where}"),
                "-",
            ))
        for kind, a, e, f, u in kinds:
            rows.append(ComparisonRow(
                quantity=quantity, compartment=compartment, kind=kind, unit=u,
                rmse=rmse(a, e), fse_percent=fse_percent(a, e),
                paper_rmse=rmse(f, e), paper_fse_percent=fse_percent(f, e),
                moments=moments, vs_paper_rmse=rmse(a, f), vs_paper_fse_percent=fse_percent(a, f),
            ))
    return rows


def paper_fe_vs_experiment(moments: ArrayLike | None = None) -> list[ComparisonRow]:
    """The paper's FE model vs its measurement (Table 5's RMSE and FSE rows).

    Parameters
    ----------
    moments
        Restrict to these table moments (N m); all 31 when None.

    Returns
    -------
    list of ComparisonRow
        As :func:`compare_with_table5`; ``rmse == paper_rmse`` in every row.
    """
    fe = table5_curves("fe")
    if moments is not None:
        s_pos, _, missing = match_moments(fe.moment_Nm, moments)
        if missing:
            raise ValueError(f"moments {missing} N m are not Table 5 moments")
        fe = fe.select(np.sort(s_pos))
    return compare_with_table5(fe, require_all=False)


def lift_off_moment(
    moment: ArrayLike,
    force: ArrayLike,
    axial: ArrayLike | float,
    *,
    side: str | None = None,
    fraction: float = 0.01,
) -> float | None:
    """Smallest |moment| at which an unloaded compartment's force falls to ``fraction`` of the axial load.

    Walking outwards from 0 N m on one side, the first state with force <= fraction * axial marks
    lift-off; the moment is interpolated linearly in (force - fraction * axial) between that state
    and the one before it.

    Parameters
    ----------
    moment
        (s,) moments, N m, varus positive; one state per moment.
    force
        (s,) force of the compartment that unloads (lateral for varus, medial for valgus), N.
    axial
        Axial load, N: a scalar or (s,) per state.
    side
        "varus" (moments >= 0), "valgus" (moments <= 0), or None: both, the smaller result.
    fraction
        Threshold as a fraction of the axial load (1 %).

    Returns
    -------
    float or None
        |moment| at lift-off, N m; None if the force never falls to the threshold.
    """
    m = np.asarray(moment, dtype=np.float64)
    f = np.asarray(force, dtype=np.float64)
    a = np.broadcast_to(np.asarray(axial, dtype=np.float64), m.shape)
    if f.shape != m.shape or m.ndim != 1:
        raise ValueError(f"moment shape {m.shape} and force shape {f.shape} must be one 1-D shape")
    if np.unique(m).size != m.size:
        raise ValueError(f"moments {m.tolist()} repeat; lift-off needs one state per moment")
    if side is None:
        found = [x for x in (lift_off_moment(m, f, a, side=s, fraction=fraction) for s in ("varus", "valgus"))
                 if x is not None]
        return min(found) if found else None
    if side not in ("varus", "valgus"):
        raise ValueError(f"side {side!r}: expected 'varus', 'valgus' or None")
    on_side = m >= 0.0 if side == "varus" else m <= 0.0
    order = np.argsort(np.abs(m[on_side]), kind="stable")
    mag = np.abs(m[on_side])[order]
    g = (f[on_side] - fraction * np.abs(a[on_side]))[order]
    for i in range(mag.size):
        if g[i] <= 0.0:
            if i == 0:
                return float(mag[0])
            return float(mag[i - 1] + (mag[i] - mag[i - 1]) * g[i - 1] / (g[i - 1] - g[i]))
    return None
