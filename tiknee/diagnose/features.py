"""What the simulation gets wrong: residuals per curve and state, and named features of the
measured curves against the model's, each with its uncertainty under the noise model.

Every measured state is matched to the model state of the same moment. The model's curves are
exact here (a converged solve); the uncertainty is the measurement's (:mod:`.noise`).

Features (measured value +- sigma, the model's value, z = (measured - model) / sigma):

- ``force_ratio_<side>``: measured / model force, the weighted least-squares ratio
  r = sum(m y / s^2) / sum(m^2 / s^2) over the states where both are known and the model's force
  is positive, sigma_r = 1 / sqrt(sum(m^2 / s^2)), with s the noise at the fitted value r m
  (iterated; s taken at the measured y would weight the low readings up and bias r low); the
  model's value is 1. A ratio below 1 on both
  sides is load the model carries that the sensor did not record;
- ``pressure_ratio_<side>``: the same for the peak pressures;
- ``lift_off_varus`` / ``lift_off_valgus``: |moment| at which the unloading compartment (lateral
  under varus, medial under valgus) falls to 1 % of the axial load
  (:func:`tiknee.post.lift_off_moment`), sigma by Monte Carlo under the noise model (a crossing
  between sampled states is not a smooth function of their forces);
- ``medial_share_0``: 100 M / (M + L) at 0 N m, sigma propagated from M and L;
- ``medial_share_slope``: the weighted least-squares slope of the medial share against the moment
  (% per N m) over the states where both compartments carry load (both forces above 2 sigma);
- ``lift_off_asymmetry``: varus minus valgus lift-off, N m.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from ..post.compare import lift_off_moment
from .measured import CURVES, MeasuredData
from .noise import NoiseModel

LIFT_OFF_FRACTION = 0.01  # of the axial load, as tiknee.post.lift_off_moment and the report use


@dataclass(frozen=True)
class Feature:
    name: str
    unit: str
    meaning: str
    measured: float | None
    sigma: float | None
    model: float | None

    @property
    def z(self) -> float | None:
        if self.measured is None or self.model is None or not self.sigma:
            return None
        return (self.measured - self.model) / self.sigma

    def as_dict(self) -> dict:
        return {**asdict(self), "z": self.z}


@dataclass(frozen=True)
class Residual:
    curve: str
    moment_Nm: float
    measured: float
    model: float
    sigma: float
    normalised_measured: float
    normalised_model: float

    @property
    def residual(self) -> float:
        return self.measured - self.model

    @property
    def z(self) -> float:
        return self.residual / self.sigma

    def as_dict(self) -> dict:
        return {**asdict(self), "residual": self.residual, "z": self.z}


def model_at(curves, moments) -> np.ndarray:
    """Positions in ``curves`` (a :class:`~tiknee.post.CompartmentCurves`) of the given moments."""
    m = np.asarray(curves.moment_Nm, float)
    out = []
    for x in moments:
        hit = np.flatnonzero(np.abs(m - x) <= 1e-6)
        if not hit.size:
            raise ValueError(f"moment {x:g} N m is not a state of the model run ({', '.join(f'{v:g}' for v in m)})")
        out.append(int(hit[0]))
    return np.asarray(out, dtype=np.int64)


def residuals(measured: MeasuredData, curves, noise: NoiseModel) -> list[Residual]:
    """Per curve and measured state: measured, model, sigma (the noise at the model's value: the
    hypothesis tested is measured = model + noise); and both normalised by their own maximum over
    the states the curve was measured at (as the paper normalises)."""
    idx = model_at(curves, measured.moment_Nm)
    out = []
    for c in measured.curves:
        y = measured.values[c]
        known = ~np.isnan(y)
        m = np.asarray(getattr(curves, c), float)[idx]
        y_max, m_max = float(np.max(y[known], initial=0.0)), float(np.max(m[known], initial=0.0))
        s = noise.sigma(c, m)
        for k in np.flatnonzero(known):
            out.append(Residual(c, float(measured.moment_Nm[k]), float(y[k]), float(m[k]), float(s[k]),
                                float(y[k] / y_max) if y_max > 0 else 0.0, float(m[k] / m_max) if m_max > 0 else 0.0))
    return out


def consistency(rows: list[Residual]) -> dict:
    """chi^2 = sum z^2 over all residuals, its degrees of freedom (no parameter fitted: one per
    residual), and the probability of a chi^2 at least as large under the noise model alone."""
    from scipy.stats import chi2

    z2 = float(sum(r.z ** 2 for r in rows))
    dof = len(rows)
    per_curve = {}
    for c in CURVES:
        zc = [r.z for r in rows if r.curve == c]
        if zc:
            per_curve[c] = {"chi2": float(np.sum(np.square(zc))), "dof": len(zc),
                            "p": float(chi2.sf(np.sum(np.square(zc)), len(zc)))}
    return {"chi2": z2, "dof": dof, "p": float(chi2.sf(z2, dof)) if dof else 1.0, "per_curve": per_curve}


def _ratio(y, m, noise: NoiseModel, curve: str) -> tuple[float | None, float | None]:
    ok = ~np.isnan(y) & (m > 0.0)
    if not ok.any():
        return None, None
    y, m = y[ok], m[ok]
    r = float(np.sum(m * y) / np.sum(m * m))
    for _ in range(20):  # the weights at the fitted values, to a fixed point
        w = 1.0 / noise.sigma(curve, r * m) ** 2
        den = float(np.sum(w * m ** 2))
        r_new = float(np.sum(w * m * y) / den)
        done = abs(r_new - r) <= 1e-12 * max(abs(r), 1.0)
        r = r_new
        if done:
            break
    return r, float(1.0 / math.sqrt(den))


def _lift_off(moment, force, sigma, axial, side, draws: int = 400) -> tuple[float | None, float | None]:
    """Lift-off (|M|, N m) and its sigma under the noise model.

    The lift-off of sampled states is not a smooth function of their forces (a state whose force
    crosses the threshold moves it by a whole step), so sigma is by Monte Carlo: the forces drawn
    ``draws`` times from N(force, sigma) clipped at 0 (a fixed seed: the report repeats), sigma the
    half-width of the central 68 % of the lift-offs found (draws that find none are left out).
    """
    ok = ~np.isnan(force)
    m, f, s = moment[ok], force[ok], sigma[ok]
    a = np.broadcast_to(np.asarray(axial, float), moment.shape)[ok]
    if not np.any(np.abs(m) <= 1e-9) or not np.any(m > 0 if side == "varus" else m < 0):
        return None, None
    value = lift_off_moment(m, f, a, side=side, fraction=LIFT_OFF_FRACTION)
    if value is None:
        return None, None
    rng = np.random.default_rng(20141502)
    found = [x for x in (lift_off_moment(m, np.clip(f + rng.normal(0.0, s), 0.0, None), a, side=side,
                                         fraction=LIFT_OFF_FRACTION) for _ in range(draws)) if x is not None]
    if len(found) < draws // 2:
        return float(value), None
    lo, hi = np.percentile(found, [15.865, 84.135])
    return float(value), float(0.5 * (hi - lo))


def _share(med, lat, s_med, s_lat) -> tuple[np.ndarray, np.ndarray]:
    total = med + lat
    share = np.where(total > 0, 100.0 * med / np.where(total > 0, total, 1.0), np.nan)
    ds_dm = np.where(total > 0, 100.0 * lat / np.where(total > 0, total, 1.0) ** 2, np.nan)
    ds_dl = np.where(total > 0, -100.0 * med / np.where(total > 0, total, 1.0) ** 2, np.nan)
    return share, np.sqrt((ds_dm * s_med) ** 2 + (ds_dl * s_lat) ** 2)


def features(measured: MeasuredData, curves, noise: NoiseModel, draws: int = 400) -> list[Feature]:
    """The named features of the module docstring (a feature the data cannot give: None values);
    ``draws``: the Monte Carlo draws of the lift-off sigmas."""
    idx = model_at(curves, measured.moment_Nm)
    mom = measured.moment_Nm
    axial = np.asarray(curves.axial_N, float)[idx]
    model = {c: np.asarray(getattr(curves, c), float)[idx] for c in CURVES}
    meas = {c: measured.values.get(c, np.full(mom.shape, np.nan)) for c in CURVES}
    sig = {c: noise.sigma(c, np.nan_to_num(meas[c])) for c in CURVES}
    out = []
    for side in ("medial", "lateral"):
        for kind, curve in (("force", f"{side}_force"), ("pressure", f"{side}_peak_pressure")):
            r, s = _ratio(meas[curve], model[curve], noise, curve)
            what = "force" if kind == "force" else "peak pressure"
            out.append(Feature(f"{kind}_ratio_{side}", "-", f"measured / model {side} {what}", r, s,
                               1.0 if r is not None else None))
    lift = {}
    for side, curve in (("varus", "lateral_force"), ("valgus", "medial_force")):
        value, s = _lift_off(mom, meas[curve], sig[curve], axial, side, draws)
        s = s if s is None or s > 0 else None
        mv = lift_off_moment(mom, model[curve], axial, side=side, fraction=LIFT_OFF_FRACTION) \
            if np.any(mom > 0 if side == "varus" else mom < 0) and np.any(np.abs(mom) <= 1e-9) else None
        lift[side] = (value, s, mv)
        out.append(Feature(f"lift_off_{side}", "N m", f"the moment magnitude at which the {curve.split('_')[0]} "
                           f"compartment falls to {100 * LIFT_OFF_FRACTION:g} % of the axial load", value, s, mv))
    share, s_share = _share(meas["medial_force"], meas["lateral_force"], sig["medial_force"], sig["lateral_force"])
    model_share, _ = _share(model["medial_force"], model["lateral_force"], sig["medial_force"], sig["lateral_force"])
    at0 = np.flatnonzero(np.abs(mom) <= 1e-9)
    k0 = int(at0[0]) if at0.size and not np.isnan(share[at0[0]]) else None
    out.append(Feature("medial_share_0", "%", "medial share of the compartment force at 0 N m",
                       None if k0 is None else float(share[k0]), None if k0 is None else float(s_share[k0]),
                       None if k0 is None else float(model_share[k0])))
    both = (~np.isnan(share) & (meas["medial_force"] > 2 * sig["medial_force"])
            & (meas["lateral_force"] > 2 * sig["lateral_force"]))
    slope, s_slope, m_slope = None, None, None
    if np.count_nonzero(both) >= 3:
        x, y, w = mom[both], share[both], 1.0 / s_share[both] ** 2
        X = np.column_stack([np.ones_like(x), x])
        cov = np.linalg.inv(X.T @ (w[:, None] * X))
        beta = cov @ (X.T @ (w * y))
        slope, s_slope = float(beta[1]), float(math.sqrt(cov[1, 1]))
        m_slope = float(np.polyfit(x, model_share[both], 1, w=np.sqrt(w))[0])  # the same weights
    out.append(Feature("medial_share_slope", "% per N m", "slope of the medial share over the states where both "
                       "compartments carry load", slope, s_slope, m_slope))
    (lv, sv, mv), (lg, sg, mg) = lift["varus"], lift["valgus"]
    out.append(Feature("lift_off_asymmetry", "N m", "varus minus valgus lift-off",
                       None if lv is None or lg is None else lv - lg,
                       None if lv is None or lg is None or sv is None or sg is None else math.hypot(sv, sg),
                       None if mv is None or mg is None else mv - mg))
    return out
