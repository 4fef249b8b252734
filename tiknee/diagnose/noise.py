"""The noise model of measured compartment data: a relative error per curve plus an absolute floor.

sigma(y) = sqrt((rel y)^2 + floor^2), per state and curve, the errors independent between states.

Defaults and why (Tekscan thin-film sensors such as the K-scan 4010 of Mootanah et al. 2014):

- relative 10 % on forces and peak pressures: Brimacombe et al. 2009 (J Biomech Eng 131:034503)
  measured calibration errors of 2.7 % of the tested range (rms) with Tekscan's power
  calibration and up to 24 % with its linear ones; Wilharm et al. 2013 (BioMed Res Int
  2013:829171) found K-scan readings in cadaver knees fall by 1-2 % per loading cycle (up to
  17 % over 12 cycles), which a sweep of 31 states accumulates in part; Fregly and Sawyer 2003
  (J Biomech 36:609-613) estimated the sensel discretisation error at 1-4 % of contact force and
  peak pressure. 10 % is their sum in round figures, not a fit to any data;
- floors of 5 N and 0.1 MPa: what a compartment reads when it carries almost nothing (1.3 % of
  the 374 N axial load, near the 1 % lift-off threshold of :func:`tiknee.post.lift_off_moment`,
  and a pressure of a few sensels at the sensor's low end), so that a zero reading is not taken
  as exact.

Every figure is overridable (``tiknee diagnose --noise force_rel=0.05,pressure_abs=0.2``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np


@dataclass(frozen=True)
class NoiseModel:
    """Per-curve relative error and absolute floor (N for forces, MPa for pressures)."""

    force_rel: float = 0.10
    force_abs: float = 5.0
    pressure_rel: float = 0.10
    pressure_abs: float = 0.10

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0.0):
                raise ValueError(f"NoiseModel.{f.name} = {v!r}: expected a finite number >= 0")
        if self.force_rel == 0 and self.force_abs == 0 or self.pressure_rel == 0 and self.pressure_abs == 0:
            raise ValueError("NoiseModel: a curve's relative error and floor are both 0; measured data has noise")

    def sigma(self, curve: str, values) -> np.ndarray:
        """The standard deviation (the curve's unit) of measured ``values`` of ``curve``."""
        rel, floor = (self.force_rel, self.force_abs) if curve.endswith("force") else \
            (self.pressure_rel, self.pressure_abs)
        v = np.abs(np.asarray(values, float))
        return np.sqrt((rel * v) ** 2 + floor ** 2)

    @classmethod
    def parse(cls, text: str) -> "NoiseModel":
        """``name=value,...`` over the defaults (``tiknee diagnose --noise``)."""
        kw = {}
        names = [f.name for f in fields(cls)]
        for item in filter(None, (t.strip() for t in text.split(","))):
            name, sep, value = item.partition("=")
            if not sep or name.strip() not in names:
                raise ValueError(f"--noise {text!r}: {item!r}; expected name=value with a name of {', '.join(names)}")
            try:
                kw[name.strip()] = float(value)
            except ValueError:
                raise ValueError(f"--noise {text!r}: {value.strip()!r} is not a number") from None
        try:
            return cls(**kw)
        except ValueError as exc:
            raise ValueError(f"--noise {text!r}: {exc}") from None
