"""Fitting a candidate's parameters to measured data, its uncertainty, and its held-out score.

The data are the measured values y_j (curve and state per row) with sigma_j = the noise model at
the model's value (:func:`tiknee.diagnose.features.residuals` tests the same hypothesis):
chi^2(theta) = sum_j ((y_j - m_j(theta)) / sigma(m_j(theta)))^2 over the absolute curves.

**Fit** (:func:`fit`): bounded weighted least squares by Levenberg-Marquardt. The sensitivities
dm/dtheta are finite differences, a step of 10 % of the prior range from the starting point
(the baseline's, shared by every fit from it), then updated by Broyden's rank-one secant from
each new evaluation, so an iteration costs one sweep; the columns of measurement-only
parameters (the sensor's) are recomputed by finite differences at every iterate, as they cost no
sweep. Each step solves the damped, bounded linear problem (``scipy.optimize.lsq_linear``), within
the prior range and within a trust region of 30 % of it per step (a secant Jacobian is not
to be believed further; a far step can also land where the solver needs many times the
increments: a medial dish near the condyle's radius took 5000-11 000 a state against 600); a
step that does not lower chi^2 is rejected and the damping raised (and so, before any
evaluation, is one that the linear model itself predicts to raise chi^2). It stops when the step is
below 1 % of every prior range, the predicted gain below 0.05 in chi^2 (a measurement model,
whose evaluations cost no sweep: both below :data:`FREE_TOL`), or after ``max_evals``
evaluations. Parameter covariance: (J^T W J)^-1 at the end (J the last secant Jacobian), and
the correlation from it. For a measurement model, whose evaluations are free, the
profile-likelihood intervals (:func:`profile_interval`).

**Cross-validation** (:func:`cross_validate`): the states split into two folds (alternate
states in moment order: the even-placed and the odd-placed), the parameters fitted on one fold
and scored on the other, both ways; the held-out chi^2 is summed. The fold fits use the fit's
final linearisation (m and J at the full-data optimum; a sensor-only candidate refits
exactly, as it costs nothing), which keeps a fold fit from needing sweeps of its own.

**Held-out gain and its test** (:func:`heldout_test`): the per-row held-out differences
d_j = z_j(baseline)^2 - z_j(candidate)^2, their sum the gain; its one-sided p-value by the
Wilcoxon signed-rank test of the d_j (under the null hypothesis that the candidate predicts
held-out data no better than the baseline, the d_j are symmetric about 0). A rank test, so that
a few rows of large d_j (a sign-flip test of the sum is dominated by them) do not hide a gain
that most rows share.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

FD_FRACTION = 0.10
STEP_TOL = 0.01
GAIN_TOL = 0.05
FREE_TOL = 1e-4
"""The step and gain tolerances of a fit whose every parameter costs no sweep (a measurement
model): iterated to 1e-4 of the prior ranges and of chi^2, since an evaluation is free and its
chi^2 is the reference of the profile intervals; at :data:`STEP_TOL` it could stop 1 % of the
range from its optimum, where a calibration's standard error is about 1.4 % of the range."""
MAX_STEPS = 30
TRUST = 0.3


@dataclass
class Problem:
    """Measured rows: ``y`` (r,), their ``curve`` names and ``moment`` (N m), their CV ``fold``
    (0 or 1), and the noise model."""

    y: np.ndarray
    curve: list
    moment: np.ndarray
    fold: np.ndarray
    noise: object

    @classmethod
    def from_measured(cls, measured, noise, moments=None) -> "Problem":
        """Every known value of ``measured`` at the states ``moments`` (None: all) as rows; folds
        alternate over the states in moment order."""
        keep = np.ones(len(measured.moment_Nm), bool) if moments is None else np.array(
            [np.any(np.abs(np.asarray(moments, float) - m) <= 1e-6) for m in measured.moment_Nm])
        order = np.argsort(measured.moment_Nm[keep])
        fold_of = {float(m): int(i % 2) for i, m in enumerate(measured.moment_Nm[keep][order])}
        y, curve, moment, fold = [], [], [], []
        for c in measured.curves:
            for k in np.flatnonzero(keep):
                v = measured.values[c][k]
                if not np.isnan(v):
                    y.append(float(v))
                    curve.append(c)
                    moment.append(float(measured.moment_Nm[k]))
                    fold.append(fold_of[float(measured.moment_Nm[k])])
        return cls(np.asarray(y), curve, np.asarray(moment), np.asarray(fold, dtype=np.int64), noise)

    def vector(self, curves: dict) -> np.ndarray:
        """The model's values at the rows (``curves``: name -> array over states, with moment_Nm)."""
        m = np.asarray(curves["moment_Nm"], float)
        idx = [int(np.flatnonzero(np.abs(m - x) <= 1e-6)[0]) for x in self.moment]
        return np.array([curves[c][k] for c, k in zip(self.curve, idx)], float)

    def sigma(self, m: np.ndarray, rows=None) -> np.ndarray:
        """The noise model's sigma at model values ``m``, of all rows or (boolean ``rows``) of those
        rows, ``m`` then being theirs alone."""
        curve = self.curve if rows is None else [c for c, k in zip(self.curve, rows) if k]
        return np.array([float(self.noise.sigma(c, v)) for c, v in zip(curve, m)])

    def z(self, m: np.ndarray) -> np.ndarray:
        return (self.y - m) / self.sigma(m)

    def chi2(self, m: np.ndarray, rows=None) -> float:
        z = self.z(m)
        return float(np.sum(z[rows] ** 2) if rows is not None else np.sum(z ** 2))


@dataclass
class Fit:
    """A fitted candidate: its parameter keys, values, standard errors and correlation, chi^2,
    the model at the optimum and its linearisation, and the evaluations it took."""

    keys: tuple
    theta: np.ndarray
    m: np.ndarray
    J: np.ndarray
    chi2: float
    se: np.ndarray
    corr: np.ndarray
    evaluations: int
    history: list = field(default_factory=list)
    converged: bool = True
    message: str = ""
    ci95: np.ndarray | None = None
    """(k, 2) profile-likelihood 95 % intervals (:func:`profile_interval`); None: not profiled."""


def _covariance(prob: Problem, m, J) -> tuple[np.ndarray, np.ndarray]:
    A = J / prob.sigma(m)[:, None]
    cov = np.linalg.pinv(A.T @ A)
    se = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    blind = np.linalg.norm(A, axis=0) <= 1e-12 * max(1.0, float(np.linalg.norm(A)))
    se[blind] = np.inf  # the data do not see this parameter: no uncertainty can be given
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(se, se)
    return se, np.nan_to_num(corr)


def _linear_step(prob: Problem, m, J, theta, low, high, lam, rows=None) -> np.ndarray:
    """The bounded, damped Gauss-Newton step in units of the prior ranges: towards the least
    chi^2 of the linear model m + J step, sigma taken at the linear model's own prediction (three
    Gauss-Newton iterations on z = (y - pred) / sigma(pred), whose Jacobian carries sigma's own
    slope). Weights merely re-taken at the prediction have a fixed point that is not chi^2's
    least where sigma grows with the value (docs/diagnosis.md). Of the three iterates (no line
    search) the one of the least linearised chi^2 (damping included) is returned."""
    from scipy.optimize import lsq_linear

    width = high - low
    rows = np.ones(len(m), bool) if rows is None else rows
    Js = (J * width)[rows]
    y, m_r = prob.y[rows], m[rows]
    lb = np.maximum((low - theta) / width, -TRUST)
    ub = np.minimum((high - theta) / width, TRUST)
    ds = np.zeros(len(theta))
    best, best_chi = None, np.inf
    for _ in range(3):
        pred = m_r + Js @ ds
        s = prob.sigma(pred, rows)
        h = 1e-6 * np.maximum(1.0, np.abs(pred))
        slope = (prob.sigma(pred + h, rows) - prob.sigma(pred - h, rows)) / (2.0 * h)  # d sigma / d m, per row
        z = (y - pred) / s
        A = -(1.0 + z * slope)[:, None] * Js / s[:, None]  # dz / d(step)
        b = -z
        if lam > 0:  # damping on the whole step
            A = np.vstack([A, math.sqrt(lam) * np.eye(len(theta))])
            b = np.concatenate([b, -math.sqrt(lam) * ds])
        ds = np.clip(ds + lsq_linear(A, b, bounds=(lb - ds, ub - ds + 1e-15)).x, lb, ub)
        pred = m_r + Js @ ds
        chi = float(np.sum(((y - pred) / prob.sigma(pred, rows)) ** 2) + lam * ds @ ds)
        if chi < best_chi:  # the iterations carry no line search: keep the best of the three
            best, best_chi = ds, chi
    return best * width


def fit(prob: Problem, model, theta0, low, high, cheap, *, m0=None, J0=None, max_evals: int = 5,
        keys=()) -> Fit:
    """Levenberg-Marquardt from ``theta0`` (see the module docstring).

    ``model(list of theta) -> list of model vectors`` (None where an evaluation failed), run as
    one batch; ``cheap`` (p,) bool: columns that cost no sweep; ``m0``, ``J0``: the model and
    Jacobian at ``theta0`` when known (the shared baseline sensitivities). The stopping tests
    (fractions of the prior ranges; chi^2) are :data:`STEP_TOL` and :data:`GAIN_TOL`, or
    :data:`FREE_TOL` where every column is ``cheap``."""
    theta = np.asarray(theta0, float).copy()
    low, high, cheap = np.asarray(low, float), np.asarray(high, float), np.asarray(cheap, bool)
    free = bool(cheap.all())
    step_tol = FREE_TOL if free else STEP_TOL
    gain_tol = FREE_TOL if free else GAIN_TOL
    width = high - low
    evals = 0
    cheap_at = None  # the iterate whose sensor columns J holds

    def fd_points(th, cols):
        pts = []
        for i in cols:
            h = FD_FRACTION * width[i] * (1.0 if high[i] - th[i] >= th[i] - low[i] else -1.0)
            t = th.copy()
            t[i] += h
            pts.append(t)
        return pts

    if m0 is None or J0 is None:
        cols = list(range(len(theta)))
        pts = fd_points(theta, cols)
        res = model([theta] + pts)
        evals += sum(not c for c in cheap) + 1
        if res[0] is None or any(r is None for r in res[1:]):
            raise RuntimeError("the sensitivities could not be evaluated (a sweep failed)")
        m = res[0]
        J = np.column_stack([(r - m) / (p[i] - theta[i]) for r, p, i in zip(res[1:], pts, cols)])
        cheap_at = theta.copy()  # every column, the sensor's included, is at theta0
    else:
        m, J = np.asarray(m0, float), np.asarray(J0, float).copy()
    chi = prob.chi2(m)
    history = [(theta.copy(), chi)]
    lam, converged, message = 0.0, False, ""
    for _ in range(MAX_STEPS):
        if cheap.any() and (cheap_at is None or np.any(cheap_at != theta)):
            # the sensor columns at this iterate, exactly by differences (no sweep); a damped
            # retry or a rejected step leaves the iterate, and so these columns, as they were
            cols = list(np.flatnonzero(cheap))
            pts = fd_points(theta, cols)
            res = model(pts)
            if all(r is not None for r in res):
                for r, p, i in zip(res, pts, cols):
                    J[:, i] = (r - m) / (p[i] - theta[i])
                cheap_at = theta.copy()
        step = _linear_step(prob, m, J, theta, low, high, lam)
        predicted_gain = chi - prob.chi2(m + J @ step)
        small = bool(np.all(np.abs(step) <= step_tol * width))
        if predicted_gain < 0.0 and not small and lam <= 1e4:  # the linear model's step overshoots
            lam = max(10.0 * lam, 1e-2)  # damp it and solve again: no evaluation spent
            continue
        if small or predicted_gain < gain_tol:
            converged, message = True, "converged: step or predicted gain below tolerance"
            break
        if lam > 1e4:
            converged, message = True, "converged: no step lowers chi^2"
            break
        if evals >= max_evals and not free:
            message = f"stopped after {evals} sweeps"
            break
        new = theta + step
        m_new = model([new])[0]
        evals += 0 if free else 1
        if m_new is None:
            lam = max(10.0 * lam, 1e-2)
            message = "an evaluation failed; damping raised"
            continue
        sweep_cols = ~cheap
        if np.any(step[sweep_cols] != 0.0):  # Broyden's secant update of the sweep columns
            ds = step[sweep_cols]
            J[:, sweep_cols] += np.outer(m_new - m - J @ step, ds) / float(ds @ ds)
        chi_new = prob.chi2(m_new)
        history.append((new.copy(), chi_new))
        if chi_new < chi:
            theta, m, chi = new, m_new, chi_new
            lam = lam / 10.0 if lam > 1e-2 else 0.0
        else:
            lam = max(10.0 * lam, 1e-2)
    else:
        message = f"stopped after {MAX_STEPS} steps"
    se, corr = _covariance(prob, m, J)
    return Fit(tuple(keys), theta, m, J, chi, se, corr, evals, history, converged, message)


PROFILE_LEVEL = 0.95
"""Confidence level of the profile-likelihood intervals."""
PROFILE_SCAN = 32
"""Points per side of a profile scan, from the optimum to the prior bound."""
PROFILE_BISECT = 8
"""Bisections of the first scan interval whose end exceeds the quantile."""


def profile_interval(prob: Problem, model, f: Fit, low, high, *, level: float = PROFILE_LEVEL) -> np.ndarray:
    """Each parameter's profile-likelihood interval at ``level`` (k, 2), for a model whose
    evaluations cost no sweep (a measurement model on a run file).

    The interval of parameter i holds the values t where the profile chi^2 (the least chi^2
    over the other parameters with theta_i = t) exceeds the least chi^2 by less than the
    chi^2(1) quantile q (3.84 at 95 %), clipped to the prior range. Unlike theta_i +- 1.96 se,
    it is not the linearised model's. The sensor's chi^2 is flat and then steep as the sheet's
    rim crosses rows of sensels, and its placement and coverage trade off along a curved valley:
    there value +- 1.96 se runs past each parameter's lower prior bound, where the profile spans
    27 % and 40 % of the priors (docs/diagnosis.md).

    Each side is scanned (:data:`PROFILE_SCAN` points from the optimum to the bound, the others
    refitted at each, starting where the last point's refit ended, so that the scan follows a
    curved valley), and its first crossing bisected (:data:`PROFILE_BISECT` times); a side that
    stays below q ends at the bound. So the interval is the stretch around the optimum up to
    the first crossing: a second basin beyond it is not looked for. The refits stop at
    :data:`FREE_TOL` of their ranges; on the curved test the ends lie within 0.023 % of the
    interval's width of the exact profile's. The reference is the fit's chi^2. A failed
    evaluation counts as above q.

    Not used for re-simulated parameters: on the hidden-effect tests' 3 mm knee, at its
    equilibrium tolerance of 5e-3, the chi^2 along a load-line offset went 9.70, 13.11 at -7.0403
    and -7.00 mm, so a profile of single sweeps follows the solver's scatter; their
    interval stays value +- 1.96 se, the slope taken over 5 % of the prior range."""
    from scipy.stats import chi2 as chi2_dist

    theta, low, high = np.asarray(f.theta, float), np.asarray(low, float), np.asarray(high, float)
    k = len(theta)
    q = float(chi2_dist.ppf(level, 1))

    def excess(i, t_i, start):  # profile chi^2 - fit's chi^2 - q with theta_i = t_i; and the others' optimum
        t = start.copy()
        t[i] = t_i
        m = model([t])[0]
        if m is None:
            return np.inf, start
        others = [j for j in range(k) if j != i]
        if not others:
            return prob.chi2(m) - f.chi2 - q, t

        def sub(thetas):
            full = [t.copy() for _ in thetas]
            for x, th in zip(full, thetas):
                x[others] = th
            return model(full)

        g = fit(prob, sub, t[others], low[others], high[others], np.ones(len(others), bool), m0=m,
                J0=f.J[:, others].copy())
        t[others] = g.theta
        return g.chi2 - f.chi2 - q, t

    ci = np.column_stack([low, high]).astype(float)
    for i in range(k):
        for side, bound in ((0, low[i]), (1, high[i])):
            if bound == theta[i]:  # the fit at this bound
                continue
            prev, start = theta[i], theta
            for t_i in np.linspace(theta[i], bound, PROFILE_SCAN + 1)[1:]:
                e, t_opt = excess(i, t_i, start)
                if e >= 0.0:
                    a, b = prev, t_i
                    for _ in range(PROFILE_BISECT):
                        mid = 0.5 * (a + b)
                        a, b = (a, mid) if excess(i, mid, start)[0] >= 0.0 else (mid, b)
                    ci[i, side] = 0.5 * (a + b)
                    break
                prev, start = t_i, t_opt  # the next point's refit starts where this one's ended
    return ci


def linear_fit(prob: Problem, m0, J0, theta0, low, high, rows=None) -> tuple[np.ndarray, np.ndarray]:
    """The linearised fit from (m0, J0) at theta0 on ``rows``: its parameters and the linear model's prediction."""
    step = _linear_step(prob, m0, J0, np.asarray(theta0, float), np.asarray(low, float), np.asarray(high, float),
                        0.0, rows)
    return np.asarray(theta0, float) + step, m0 + J0 @ step


def cross_validate(prob: Problem, f: Fit, low, high, refit=None) -> np.ndarray:
    """Held-out model values per row: each fold's rows predicted from the parameters fitted on the
    other fold (the linearisation at ``f``; ``refit(rows) -> model vector`` instead where given)."""
    pred = np.empty_like(prob.y)
    for k in (0, 1):
        train, test = prob.fold != k, prob.fold == k
        if not train.any() or not test.any():
            pred[test] = f.m[test]
            continue
        if refit is not None:
            pred[test] = refit(train)[test]
        else:
            _, lin = linear_fit(prob, f.m, f.J, f.theta, low, high, rows=train)
            pred[test] = lin[test]
    return pred


def heldout_test(prob: Problem, m_ref, m_new) -> tuple[float, float]:
    """The held-out gain sum_j (z_ref^2 - z_new^2) and the one-sided p-value of the Wilcoxon
    signed-rank test of the per-row differences (the alternative: ``m_new`` predicts better)."""
    from scipy.stats import wilcoxon

    d = prob.z(m_ref) ** 2 - prob.z(m_new) ** 2
    gain = float(np.sum(d))
    if len(d) == 0 or not np.any(np.abs(d) > 1e-12 * max(1.0, float(np.max(np.abs(d))))):
        return gain, 1.0
    return gain, float(wilcoxon(d, alternative="greater", zero_method="wilcox").pvalue)
