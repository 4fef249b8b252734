"""Measured compartment data: a CSV with the columns of ``tiknee/data/mootanah2014_table5.csv``.

Rows are states (``moment_Nm``, N m, varus positive); the measured curves are the ``*_exp``
columns: medial and lateral compartment force (N) and peak pressure (MPa). Any subset of the
states and of the four curves may be given, and a cell may be empty (or ``nan``) where a value
was not measured. The table's other columns (the paper's FE model, ``*_fe``, and the medial
ratio) are accepted and not read: the ratio follows from the forces, and the paper's FE is not a
measurement. Lines starting with ``#`` are comments. Every mistake is one
:class:`MeasuredDataError` naming the file, the line and the column.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

CURVES = ("medial_force", "lateral_force", "medial_peak_pressure", "lateral_peak_pressure")
"""The four measured curves, named as :class:`~tiknee.post.CompartmentCurves` names them."""

COLUMN_OF = {"medial_force": "medial_force_exp", "lateral_force": "lateral_force_exp",
             "medial_peak_pressure": "medial_pressure_exp", "lateral_peak_pressure": "lateral_pressure_exp"}
UNIT_OF = {"medial_force": "N", "lateral_force": "N", "medial_peak_pressure": "MPa", "lateral_peak_pressure": "MPa"}
NOT_READ = ("medial_force_fe", "lateral_force_fe", "medial_pressure_fe", "lateral_pressure_fe", "medial_ratio_exp",
            "medial_ratio_fe")
MISSING = ("", "nan", "na", "n/a", "-")


class MeasuredDataError(ValueError):
    """A measured-data file that cannot be read: one line naming the file, line and column."""


@dataclass(frozen=True)
class MeasuredData:
    """Measured curves over states: ``moment_Nm`` (s,), and per curve given (s,) values (NaN: not
    measured at that state)."""

    source: str
    moment_Nm: np.ndarray
    values: dict

    @property
    def curves(self) -> tuple[str, ...]:
        """The curves the file gives, in :data:`CURVES` order."""
        return tuple(c for c in CURVES if c in self.values)

    def check_moments(self, moments, scenario: str) -> None:
        """Every measured moment must be a state of the baseline (``moments``, N m)."""
        have = np.asarray(moments, float)
        lacking = [float(m) for m in self.moment_Nm if not np.any(np.abs(have - m) <= 1e-6)]
        if lacking:
            raise MeasuredDataError(
                f"{self.source}: moments {', '.join(f'{m:g}' for m in lacking)} N m are not states of the baseline "
                f"{scenario} (its moments: {', '.join(f'{m:g}' for m in have)})")


def read_measured(path: str | Path) -> MeasuredData:
    """Read and check a measured-data CSV (see the module docstring)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")  # a spreadsheet's byte-order mark
    except (OSError, UnicodeDecodeError) as exc:
        raise MeasuredDataError(f"{path}: cannot be read ({getattr(exc, 'strerror', None) or exc})") from None
    return parse_measured(text, str(path))


def parse_measured(text: str, source: str) -> MeasuredData:
    lines = [(i + 1, ln) for i, ln in enumerate(text.splitlines()) if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise MeasuredDataError(f"{source}: no header line; expected moment_Nm and measured columns "
                                f"({', '.join(COLUMN_OF.values())})")
    rows = list(csv.reader(io.StringIO("\n".join(ln for _, ln in lines))))
    header = [h.strip() for h in rows[0]]
    known = ("moment_Nm", *COLUMN_OF.values(), *NOT_READ)
    for h in header:
        if h not in known:
            raise MeasuredDataError(f"{source} line {lines[0][0]}: unknown column {h!r}; expected moment_Nm and any "
                                    f"of {', '.join(COLUMN_OF.values())} (also accepted, not read: "
                                    f"{', '.join(NOT_READ)})")
    if len(set(header)) != len(header):
        raise MeasuredDataError(f"{source} line {lines[0][0]}: a column repeats ({', '.join(header)})")
    if "moment_Nm" not in header:
        raise MeasuredDataError(f"{source} line {lines[0][0]}: no moment_Nm column")
    given = [c for c in CURVES if COLUMN_OF[c] in header]
    if not given:
        raise MeasuredDataError(f"{source}: no measured column; expected any of {', '.join(COLUMN_OF.values())}")
    moments, values = [], {c: [] for c in given}
    for (line, _), row in zip(lines[1:], rows[1:]):
        if len(row) != len(header):
            raise MeasuredDataError(f"{source} line {line}: {len(row)} values, expected {len(header)} "
                                    f"({', '.join(header)})")
        cells = dict(zip(header, (c.strip() for c in row)))
        m = _number(cells["moment_Nm"], source, line, "moment_Nm", allow_missing=False)
        if any(abs(m - x) <= 1e-9 for x in moments):
            raise MeasuredDataError(f"{source} line {line}: moment_Nm {m:g} appears twice; expected one row per state")
        moments.append(m)
        for c in given:
            v = _number(cells[COLUMN_OF[c]], source, line, COLUMN_OF[c])
            if v < 0.0:
                raise MeasuredDataError(f"{source} line {line}: {COLUMN_OF[c]} = {v:g}: a negative "
                                        f"{'force' if c.endswith('force') else 'pressure'}; expected >= 0 "
                                        f"{UNIT_OF[c]}")
            values[c].append(v)
    if not moments:
        raise MeasuredDataError(f"{source}: a header and no state; expected one row per moment")
    out = {c: np.asarray(v, float) for c, v in values.items()}
    for c, v in out.items():
        if np.all(np.isnan(v)):
            raise MeasuredDataError(f"{source}: column {COLUMN_OF[c]} is empty (no value in any row); leave the column "
                                    "out if it was not measured")
    return MeasuredData(source, np.asarray(moments, float), out)


def _number(cell: str, source: str, line: int, column: str, allow_missing: bool = True) -> float:
    if cell.lower() in MISSING:
        if allow_missing:
            return math.nan
        raise MeasuredDataError(f"{source} line {line}: {column} is empty; every row needs its moment")
    try:
        v = float(cell)
    except ValueError:
        raise MeasuredDataError(f"{source} line {line}: {column} = {cell!r} is not a number") from None
    if not math.isfinite(v):
        raise MeasuredDataError(f"{source} line {line}: {column} = {cell!r}: expected a finite number, or an "
                                "empty cell where nothing was measured")
    return v
