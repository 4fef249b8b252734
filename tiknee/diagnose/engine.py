"""The diagnosis: name the cause of a discrepancy, extend the model, measure the gain.

Given measured data, a baseline knee scenario and the noise model:

1. **Sensitivities.** The baseline sweep and, for each catalogue parameter that needs a new
   solve, one sweep a finite-difference step (10 % of its prior range) away: one batch of
   independent jobs (:class:`~tiknee.diagnose.evaluate.Evaluator`), shared by every candidate's
   fit and cached for the next diagnosis of the same baseline.
2. **Screening.** Each candidate's linearised bounded fit from those sensitivities (no sweep),
   ranked by its predicted chi^2 gain; the ``refine`` best of those that re-simulate (default
   all) and every measurement-only candidate are then fitted in earnest
   (:func:`~tiknee.diagnose.fit.fit`, one sweep per iteration, at most ``max_evals``), and their
   Jacobian taken afresh at the optimum by finite differences (one sweep per parameter, side
   by side).
3. **Score.** Each fitted candidate's two-fold cross-validated prediction and its held-out gain
   over the baseline, tested by a one-sided Wilcoxon signed-rank test at level
   :data:`LEVEL_CAUSE`; also its in-sample chi^2, AIC = chi^2 + 2k and BIC = chi^2 + k ln n.
4. **Decision.**

   - the baseline is consistent with the noise model (chi^2 test at :data:`LEVEL_NOISE`): "no
     discrepancy beyond noise";
   - else, no candidate has a significant held-out gain: "unexplained". With ``masked_pairs``
     (off by default) a search for a measurement effect that masks a physical one comes first
     (a sheet that reads the medial pad low hides a load line that moves force medially, and
     each fitted alone is spoilt by the other): every pair of a re-simulating and a
     measurement-only candidate is screened (:func:`_masked_pairs`): exactly in the
     measurement parameters (a grid over their prior on the baseline's run) and linearly in the
     physical ones (the baseline's sensitivities); the ``forward`` best are fitted jointly from
     there (the measurement parameters gridded again on the sweep at the physical start). A
     pair is named only if its held-out gain over the baseline is significant at
     :data:`LEVEL_CAUSE` divided by the number of pairs screened (Bonferroni: the search has
     that many chances to find a spurious pair) and its gain over each of its members alone is
     significant at :data:`LEVEL_CAUSE` (each member needed). If none is, "unexplained". Off
     by default: on the hidden-effect tests' 3 mm knee it found a hidden load line and
     calibration (seed 3110) at p = 0.0032, short of its level, and named a catalogue pair
     (ligament prestrain and calibration) for the out-of-catalogue 70 % robot moment (seed 3105)
     at a level it passed;
   - else the named cause is the candidate of the largest significant held-out gain. Where it
     leaves a misfit beyond the noise (chi^2 over n - k at :data:`LEVEL_NOISE`), a second
     mechanism is tried (forward selection: the ``forward`` other candidates of the largest
     held-out gains, significant alone or not and refined or not, since the first can mask the
     second) and added only if the pair's held-out gain over the first alone is itself
     significant at the same level;
   - the chosen model consistent with the noise model (chi^2 over n - k degrees of freedom at
     :data:`LEVEL_NOISE`): "explained"; else "partly explained", with the residual that remains.
     So an effect outside the catalogue that a candidate only partly mimics is never called
     explained. Every other fitted candidate whose held-out prediction the named cause's is not
     significantly better than (the same test, level :data:`LEVEL_NOISE`) is listed as not
     distinguished from it by these data.

   An explained measurement model's parameters get profile-likelihood 95 % intervals
   (:func:`~tiknee.diagnose.fit.profile_interval`, at no sweep) in place of value +- 1.96 se,
   which is far off where the sensor's chi^2 is flat, then steep; a re-simulated or a partly
   explained model keeps value +- 1.96 se.

5. **Extension.** The chosen mechanisms at their fitted values are the extended scenario
   (``OUT/extended_scenario.json``, a scenario file ``tiknee run --scenario-file`` runs) and the
   extended sensor (``OUT/extended_sensor.json``, the measurement model applied to its run).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .fit import FD_FRACTION, Fit, Problem, cross_validate, fit, heldout_test, linear_fit, profile_interval
from .mechanisms import Mechanism, apply, off_values

LEVEL_CAUSE = 0.01
"""Level of the held-out gain's test for naming a cause and for adding a second one."""
LEVEL_NOISE = 0.01
"""Level of the chi^2 consistency tests (baseline, and the chosen model's residual). 0.01, not
0.05: data of noise alone would be called a discrepancy in one diagnosis of twenty at 0.05 (a
seed of the hidden-effect tests' null case, chi^2 33.1 over 20 values, p = 0.033, was one)."""
LOCAL_FD = 0.05
"""Finite-difference step at a fit's optimum, as a fraction of the prior range."""


@dataclass
class Candidate:
    """One candidate (a mechanism, or a pair in forward selection) as scored."""

    name: str
    mechanisms: list
    fit: Fit
    refined: bool
    cv: np.ndarray = None
    gain: float = 0.0
    p: float = 1.0
    extra: dict = field(default_factory=dict)

    @property
    def k(self) -> int:
        return len(self.fit.keys)


class Model:
    """The model vector of parameter values: the scenario and sensor of ``apply`` evaluated
    through the evaluator (sweeps as one batch of jobs)."""

    def __init__(self, prob: Problem, baseline, evaluator, progress=None):
        self.prob, self.baseline, self.ev = prob, baseline, evaluator
        self.progress = progress

    def __call__(self, mechanisms: list, keys, thetas) -> list:
        setups = [apply(self.baseline, mechanisms, dict(zip(keys, th))) for th in thetas]
        status = self.ev.ensure([sc for sc, _ in setups])
        out = []
        for (sc, sensor), msg in zip(setups, status):
            out.append(None if msg else self.prob.vector(self.ev.curves(sc, sensor)))
        return out

    def bound(self, mechanisms, keys):
        return lambda thetas: self(mechanisms, keys, thetas)


def _ranges(mechanisms, baseline):
    keys, low, high, cheap = [], [], [], []
    offs = off_values(mechanisms, baseline)
    for m in mechanisms:
        for p, key in zip(m.parameters, m.names):
            keys.append(key)
            low.append(p.low)
            high.append(p.high)
            cheap.append(p.path.startswith("sensor."))
    return keys, np.array([offs[k] for k in keys]), np.array(low), np.array(high), np.array(cheap)


def sensitivities(model: Model, mechanisms: list[Mechanism], baseline) -> tuple[np.ndarray, dict]:
    """The baseline's model vector and each parameter's finite-difference column (key -> (r,)),
    every sweep in one batch."""
    keys, off, low, high, _ = _ranges(mechanisms, baseline)
    width = high - low
    points = [off.copy()]
    for i in range(len(keys)):
        t = off.copy()
        t[i] += FD_FRACTION * width[i] * (1.0 if high[i] - off[i] >= off[i] - low[i] else -1.0)
        points.append(t)
    res = model(mechanisms, keys, points)
    if res[0] is None:
        raise RuntimeError("the baseline sweep failed; nothing to diagnose against")
    cols = {}
    for key, t, r in zip(keys, points[1:], res[1:]):
        i = keys.index(key)
        cols[key] = None if r is None else (r - res[0]) / (t[i] - off[i])
    return res[0], cols


def _candidate(prob, model, mech_list, baseline, m0, cols, refine: bool, max_evals: int, name=None,
               start=None) -> Candidate:
    keys, off, low, high, cheap = _ranges(mech_list, baseline)
    if any(cols.get(k) is None for k in keys):
        raise RuntimeError(f"{name or mech_list[0].name}: a sensitivity sweep failed")
    J0 = np.column_stack([cols[k] for k in keys])
    bound = model.bound(mech_list, keys)
    label = name or "+".join(m.name for m in mech_list)
    if refine:
        if start is None and cheap.all():  # free to evaluate: start from the best point of a grid over the prior
            f = _grid_fit(prob, bound, off, low, high, cheap, keys)
        elif start is None:
            f = fit(prob, bound, off, low, high, cheap, m0=m0, J0=J0, max_evals=max_evals, keys=keys)
        else:
            theta0, J_start = start
            if cheap.any() and not cheap.all():
                theta0, m_start = _grid_start(prob, bound, theta0, off, low, high, cheap)
            else:
                m_start = bound([theta0])[0]
            if m_start is None:
                raise RuntimeError(f"{label}: the sweep at the start of the joint fit failed")
            f = fit(prob, bound, theta0, low, high, cheap, m0=m_start, J0=J_start, max_evals=max_evals, keys=keys)
    else:
        theta, pred = linear_fit(prob, m0, J0, off, low, high)
        from .fit import _covariance

        se, corr = _covariance(prob, pred, J0)
        f = Fit(tuple(keys), theta, pred, J0, prob.chi2(pred), se, corr, 0, [], True,
                "linearised from the baseline's sensitivities (not re-simulated)")
    if refine and not cheap.all():
        _local_jacobian(prob, bound, f, low, high, cheap)
    cand = Candidate(label, mech_list, f, refine)
    refit = None
    if cheap.all() and refine:  # measurement-only: each fold refitted exactly, for free
        def refit(rows):
            sub = Problem(prob.y[rows], [c for c, k in zip(prob.curve, rows) if k], prob.moment[rows],
                          prob.fold[rows], prob.noise)
            full = bound  # vectors over all rows; the sub-problem reads its rows

            def sub_model(thetas):
                return [None if v is None else v[rows] for v in full(thetas)]

            g = fit(sub, sub_model, f.theta, low, high, cheap, m0=f.m[rows], J0=f.J[rows], keys=keys)
            return bound([g.theta])[0]
    cand.cv = cross_validate(prob, f, low, high, refit=refit)
    return cand


GRID = 9
"""Points per parameter of a measurement-only candidate's start grid."""


def _prior_grid(off, low, high) -> np.ndarray:
    """(points, parameters): :data:`GRID` points per parameter across its prior range, the off
    value among them, every combination."""
    axes = [np.unique(np.concatenate([np.linspace(lo, hi, GRID), [o]])) for lo, hi, o in zip(low, high, off)]
    return np.array(np.meshgrid(*axes, indexing="ij")).reshape(len(axes), -1).T


def _grid_chi2(prob: Problem, vals) -> np.ndarray:
    """chi^2 of each model vector of a grid's evaluation; a failed (None) or non-finite one counts as infinite."""
    chis = np.array([np.inf if v is None else prob.chi2(v) for v in vals])
    chis[~np.isfinite(chis)] = np.inf
    return chis


def _grid_fit(prob: Problem, bound, off, low, high, cheap, keys) -> Fit:
    """A measurement-only candidate (no sweep per evaluation): the chi^2 over a grid of
    :data:`GRID` points per parameter across the prior range (the off point among them), and the
    fit from each of the three best; the best fit kept. Its response need not be convex (a sheet
    shifted either way loses load), so a start at the off value can fall into the wrong basin."""
    grid = _prior_grid(off, low, high)
    chis = _grid_chi2(prob, bound(list(grid)))
    best = None
    for k in np.argsort(chis)[:3]:
        if not np.isfinite(chis[k]):
            continue
        g = fit(prob, bound, grid[k], low, high, cheap, keys=keys)
        if best is None or g.chi2 < best.chi2:
            best = g
    best.message += f" (best of 3 starts from a {GRID}-point-per-parameter grid)"
    return best


def _grid_start(prob: Problem, bound, theta0, off, low, high, cheap) -> tuple[np.ndarray, np.ndarray | None]:
    """A mixed joint fit's start (re-simulating and measurement parameters both) with its
    measurement parameters at the best point of the grid of :func:`_prior_grid` over their
    prior, the re-simulating ones as given (one sweep, which the
    fit's start needs anyway, then the measurement model at each point): a member's own
    optimum, fitted with the other mechanism absent, can lie in the wrong basin of a response
    that is not convex (a sheet shifted the wrong way that makes up for a load line). The given
    start is among the points, so the start is never worse than it. Returns the start and its
    model vector (None where every point failed; the start is then the given one)."""
    grid = _prior_grid(off[cheap], low[cheap], high[cheap])
    pts = np.repeat(np.asarray(theta0, float)[None, :], len(grid) + 1, axis=0)
    pts[1:, cheap] = grid
    vals = bound(list(pts))
    k = int(np.argmin(_grid_chi2(prob, vals)))  # all failed: the first, the given start
    return pts[k], vals[k]


def _local_jacobian(prob: Problem, bound, f: Fit, low, high, cheap) -> None:
    """The sweep columns of the Jacobian at the optimum by finite differences (a step of
    :data:`LOCAL_FD` of the prior range, inwards; one batch of sweeps), for the covariance and the
    cross-validation's fold fits: the secant Jacobian of the iterations is a record of where the fit
    went, not the slope where it ended."""
    from .fit import _covariance

    width = high - low
    cols = [i for i in range(len(f.theta)) if not cheap[i]]
    pts = []
    for i in cols:
        t = f.theta.copy()
        t[i] += LOCAL_FD * width[i] * (1.0 if high[i] - t[i] >= t[i] - low[i] else -1.0)
        pts.append(t)
    res = bound(pts)
    if any(r is None for r in res):
        f.message += "; the Jacobian at the optimum is the secant one (a sweep failed)"
        return
    for i, t, r in zip(cols, pts, res):
        f.J[:, i] = (r - f.m) / (t[i] - f.theta[i])
    f.evaluations += len(cols)
    f.se, f.corr = _covariance(prob, f.m, f.J)


def diagnose(prob: Problem, baseline, mechanisms: list[Mechanism], evaluator, *, refine: int | None = None,
             max_evals: int = 4, forward: int = 2, masked_pairs: bool = False, log=None) -> dict:
    """Run the diagnosis (module docstring); returns a dict with the baseline vector, every
    candidate scored, the chosen ones and the verdict. ``masked_pairs``: where no single
    candidate is significant, search the pairs that mask each other (:func:`_masked_pairs`; off
    by default, docs/diagnosis.md says why)."""
    from scipy.stats import chi2 as chi2_dist

    say = log or (lambda *_: None)
    model = Model(prob, baseline, evaluator)
    say("sensitivities: the baseline and one sweep per parameter")
    m0, cols = sensitivities(model, mechanisms, baseline)
    n = len(prob.y)
    base_chi2 = prob.chi2(m0)
    base_p = float(chi2_dist.sf(base_chi2, n))
    screened = []
    for mech in mechanisms:
        keys, off, low, high, _ = _ranges([mech], baseline)
        J0 = np.column_stack([cols[k] for k in keys])
        _, pred = linear_fit(prob, m0, J0, off, low, high)
        screened.append((base_chi2 - prob.chi2(pred), mech))
    screened.sort(key=lambda t: -t[0])
    # the `refine` best of the candidates that re-simulate (the fits that cost sweeps), and every
    # measurement-only one: those cost none and do not take a re-simulating candidate's place
    ranked = [m for _, m in screened if m.resimulate]
    refined = ranked if refine is None else ranked[:refine]
    chosen_refine = [m for _, m in screened if not m.resimulate or m in refined]
    if base_p >= LEVEL_NOISE:  # nothing to explain: the screening's linearised fits are reported, no sweep more
        chosen_refine = [m for m in chosen_refine if not m.resimulate]
    from concurrent.futures import ThreadPoolExecutor

    def one(mech):
        say(f"fit: {mech.name}" + ("" if mech in chosen_refine else " (linearised)"))
        c = _candidate(prob, model, [mech], baseline, m0, cols, mech in chosen_refine, max_evals)
        c.gain, c.p = heldout_test(prob, m0, c.cv)
        return c

    with ThreadPoolExecutor(max_workers=max(1, getattr(evaluator, "workers", 1))) as threads:
        cands = list(threads.map(one, [m for _, m in screened]))  # the fits' sweeps run side by side
    significant = sorted([c for c in cands if c.refined and c.gain > 0 and c.p < LEVEL_CAUSE],
                         key=lambda c: -c.gain)
    result = {"n": n, "baseline_chi2": base_chi2, "baseline_p": base_p, "m0": m0, "candidates": cands,
              "chosen": [], "pairs": [], "level_cause": LEVEL_CAUSE, "level_noise": LEVEL_NOISE}
    if base_p >= LEVEL_NOISE:
        result.update(verdict="no discrepancy beyond noise", final=None)
        return result
    if not significant:
        pair = None
        if masked_pairs:
            pair = _masked_pairs(prob, model, cands, baseline, m0, cols, max_evals, forward, result, say)
        if pair is None:
            result.update(verdict="unexplained", final=None)
            return result
        return _conclude(result, pair, n, lambda c: _profile(prob, model, c, baseline, say))
    best = significant[0]
    final = best
    alike = []
    for other in cands:  # every other fitted candidate the named one does not predict significantly better
        if other is best or not other.refined or other.gain <= 0:
            continue
        _, p_ob = heldout_test(prob, other.cv, best.cv)
        if p_ob >= LEVEL_NOISE:
            alike.append({"name": other.name, "p_best_better": p_ob, "chi2": other.fit.chi2})
    result["not_distinguished"] = alike
    def pair_of(other):
        say(f"forward selection: {best.name} + {other.name}")
        mech_list = best.mechanisms + other.mechanisms
        theta0 = np.concatenate([best.fit.theta, other.fit.theta])
        J_start = np.hstack([best.fit.J, other.fit.J])
        try:
            pair = _candidate(prob, model, mech_list, baseline, m0, cols, True, max_evals, start=(theta0, J_start))
        except RuntimeError as exc:
            return {"name": f"{best.name}+{other.name}", "error": str(exc)}
        pair.gain, pair.p = heldout_test(prob, m0, pair.cv)
        g, p = heldout_test(prob, best.cv, pair.cv)
        pair.extra = {"gain_over_first": g, "p_over_first": p}
        return pair

    best_p = float(chi2_dist.sf(best.fit.chi2, max(n - best.k, 1)))
    if best_p < LEVEL_NOISE:  # a second mechanism only where the first leaves a misfit beyond the noise
        with ThreadPoolExecutor(max_workers=max(1, getattr(evaluator, "workers", 1))) as threads:
            # the second from the `forward` other candidates of the largest held-out gains,
            # significant alone or not (a gain at or below zero included) and refined or only
            # linearised (the pair's joint fit re-simulates it): a mechanism the first masks (a pad
            # that reads high over a softened cartilage) gains little alone and may screen low;
            # the pair's test over the first alone decides
            others = sorted([c for c in cands if c is not best and np.isfinite(c.gain)], key=lambda c: -c.gain)
            result["pairs"] = list(threads.map(pair_of, others[:forward]))  # side by side
    for pair in result["pairs"]:
        if isinstance(pair, dict):
            continue
        g, p = pair.extra["gain_over_first"], pair.extra["p_over_first"]
        if g > 0 and p < LEVEL_CAUSE and (final is best or g > final.extra["gain_over_first"]):
            final = pair
    return _conclude(result, final, n, lambda c: _profile(prob, model, c, baseline, say))


def _profile(prob: Problem, model: Model, c: Candidate, baseline, say) -> None:
    """The chosen model's profile-likelihood intervals (:func:`~tiknee.diagnose.fit.profile_interval`)
    into its fit, where every parameter is measurement-only (its evaluations cost no sweep)."""
    keys, _, low, high, cheap = _ranges(c.mechanisms, baseline)
    if cheap.all():
        say(f"profile: {c.name}")
        c.fit.ci95 = profile_interval(prob, model.bound(c.mechanisms, keys), c.fit, low, high)


def _conclude(result: dict, final: Candidate, n: int, profile=None) -> dict:
    """The chosen model into ``result``: "explained" where its chi^2 over n - k is consistent
    with the noise model (level :data:`LEVEL_NOISE`), else "partly explained". ``profile(final)``
    (its profile-likelihood intervals) runs only where it is explained: under a model that
    fails its own consistency test a chi^2 interval has no meaning as a confidence interval."""
    from scipy.stats import chi2 as chi2_dist

    final_p = float(chi2_dist.sf(final.fit.chi2, max(n - final.k, 1)))
    explained = final_p >= LEVEL_NOISE
    if explained and profile is not None:
        profile(final)
    result.update(final=final, final_p=final_p, chosen=[m.name for m in final.mechanisms],
                  verdict="explained" if explained else "partly explained")
    return result


def _masked_pairs(prob, model, cands, baseline, m0, cols, max_evals, forward, result, say):
    """Where no single candidate's held-out gain is significant: the pairs of one re-simulating
    and one measurement-only candidate (module docstring). Each pair is screened without a
    sweep: at every point of a :data:`GRID`-per-parameter grid over the measurement parameters'
    prior, the measurement model on the baseline's run plus the physical parameters' linearised
    bounded fit (the baseline's sensitivity columns); the pair's screening chi^2 is the best
    point's. The ``forward`` best pairs are fitted jointly from their screening optimum (its
    sweep, the measurement parameters gridded again on it by :func:`_grid_start`,
    Levenberg-Marquardt, the Jacobian at the optimum) and cross-validated. A pair is
    named if its held-out gain is significant over the baseline at ``LEVEL_CAUSE / pairs
    screened`` and over each member alone at :data:`LEVEL_CAUSE`; of those, the largest gain.
    Returns it, or None; every pair fitted is kept in ``result["pairs"]`` and the screening in
    ``result["masked_screen"]``."""
    from concurrent.futures import ThreadPoolExecutor

    resim = [c for c in cands if any(m.resimulate for m in c.mechanisms)]
    cheap = [c for c in cands if c.refined and not any(m.resimulate for m in c.mechanisms)]
    pairs = [(x, c) for x in resim for c in cheap]
    if not pairs:
        return None
    level = LEVEL_CAUSE / len(pairs)
    screen, measured_grid = [], {}
    for x, c in pairs:
        kx, offx, lowx, highx, _ = _ranges(x.mechanisms, baseline)
        kc, offc, lowc, highc, _ = _ranges(c.mechanisms, baseline)
        Jx = np.column_stack([cols[k] for k in kx])
        if c.name not in measured_grid:  # the measurement model over its grid, on the baseline's run
            grid = _prior_grid(offc, lowc, highc)
            measured_grid[c.name] = (grid, model(c.mechanisms, kc, list(grid)))
        best = None
        for g, mc in zip(*measured_grid[c.name]):
            if mc is None:
                continue
            tx, pred = linear_fit(prob, mc, Jx, offx, lowx, highx)
            chi = prob.chi2(pred)
            if best is None or chi < best[0]:
                best = (chi, np.concatenate([tx, g]))
        if best is not None:
            screen.append((best[0], x, c, best[1], Jx, kc))
    screen.sort(key=lambda t: t[0])
    result["masked_screen"] = [{"name": f"{t[1].name}+{t[2].name}", "chi2_screen": t[0]} for t in screen]

    def one(item):
        _, x, c, theta0, Jx, kc = item
        name = f"{x.name}+{c.name}"
        say(f"masked pair: {name}")
        J_start = np.hstack([Jx, np.column_stack([cols[k] for k in kc])])  # the fit redoes the cheap columns
        try:
            pair = _candidate(prob, model, x.mechanisms + c.mechanisms, baseline, m0, cols, True, max_evals,
                              start=(theta0, J_start))
        except RuntimeError as exc:
            return {"name": name, "error": str(exc)}
        pair.gain, pair.p = heldout_test(prob, m0, pair.cv)
        (g1, p1), (g2, p2) = (heldout_test(prob, member.cv, pair.cv) for member in (x, c))
        pair.extra = {"masked": True, "level": level, "pairs_screened": len(pairs), "gain_over_first": g1,
                      "p_over_first": p1, "gain_over_second": g2, "p_over_second": p2}
        return pair

    with ThreadPoolExecutor(max_workers=max(1, getattr(model.ev, "workers", 1))) as threads:
        result["pairs"] = list(threads.map(one, screen[:forward]))
    named = [p for p in result["pairs"] if not isinstance(p, dict) and p.gain > 0 and p.p < level
             and p.extra["gain_over_first"] > 0 and p.extra["p_over_first"] < LEVEL_CAUSE
             and p.extra["gain_over_second"] > 0 and p.extra["p_over_second"] < LEVEL_CAUSE]
    return max(named, key=lambda p: p.gain) if named else None


def information(c: Candidate, n: int) -> tuple[float, float]:
    """AIC and BIC of a fitted candidate (chi^2 as -2 log-likelihood up to a constant)."""
    return c.fit.chi2 + 2 * c.k, c.fit.chi2 + c.k * math.log(max(n, 1))


def fse_table(prob: Problem, m: np.ndarray) -> dict:
    """Per curve: absolute FSE (%) of the model ``m`` against the measured rows and the
    normalised FSE (each curve over its own maximum, as the paper normalises)."""
    from ..post.metrics import fse_percent

    out = {}
    for c in dict.fromkeys(prob.curve):
        rows = np.array([x == c for x in prob.curve])
        y, v = prob.y[rows], m[rows]
        if len(y) == 0 or max(y.max(), v.max()) <= 0:
            continue
        norm = fse_percent(y / y.max(), v / v.max()) if y.max() > 0 and v.max() > 0 else float("nan")
        out[c] = {"abs": fse_percent(y, v), "norm": norm}
    return out


def summary(result: dict, prob: Problem, baseline) -> dict:
    """The JSON-able summary of :func:`diagnose`'s result."""
    n = result["n"]

    def cand(c: Candidate) -> dict:
        params = []
        for i, key in enumerate(c.fit.keys):
            mech, pname = key.split(".")
            p = next(q for m in c.mechanisms for q in m.parameters if m.name == mech and q.name == pname)
            se = float(c.fit.se[i]) if np.isfinite(c.fit.se[i]) else None  # None: the data do not see it
            profiled = se is not None and c.fit.ci95 is not None
            ci95 = (None if se is None else [float(x) for x in c.fit.ci95[i]] if profiled else
                    [float(c.fit.theta[i] - 1.96 * se), float(c.fit.theta[i] + 1.96 * se)])
            params.append({"key": key, "value": float(c.fit.theta[i]), "se": se, "ci95": ci95,
                           "interval": None if se is None else "profile likelihood" if profiled else
                           "linearised (value +- 1.96 se)",
                           "unit": p.unit, "off": p.off(baseline), "prior": [p.low, p.high], "meaning": p.meaning})
        aic, bic = information(c, n)
        return {"name": c.name, "refined": c.refined, "parameters": params, "correlation": c.fit.corr.tolist(),
                "chi2": c.fit.chi2, "chi2_cv": prob.chi2(c.cv), "heldout_gain": c.gain, "p": c.p, "aic": aic,
                "bic": bic, "evaluations": c.fit.evaluations, "fit": c.fit.message,
                "fse": fse_table(prob, c.fit.m), "fse_cv": fse_table(prob, c.cv), **c.extra}

    base_aic = result["baseline_chi2"]
    out = {"rows": n, "baseline": {"chi2": result["baseline_chi2"], "p": result["baseline_p"], "aic": base_aic,
                                   "bic": base_aic, "fse": fse_table(prob, result["m0"])},
           "verdict": result["verdict"], "chosen": result["chosen"], "level_cause": result["level_cause"],
           "level_noise": result["level_noise"],
           "test": "one-sided Wilcoxon signed-rank test of the held-out gain per value (two-fold cross-validation over "
                   f"states), level {result['level_cause']:g}",
           "candidates": sorted([cand(c) for c in result["candidates"]], key=lambda d: -d["heldout_gain"]),
           "pairs": [p if isinstance(p, dict) else cand(p) for p in result["pairs"]],
           "masked_screen": result.get("masked_screen", []),
           "not_distinguished": result.get("not_distinguished", [])}
    if result.get("final") is not None:
        out["final"] = cand(result["final"])
        out["final"]["p_consistent"] = result["final_p"]
    return out
