"""The first step of a diagnosis, on synthetic curves whose truth is known: the measured-data
reader refuses each mistake in one line, the named features recover a hidden scale, lift-off and
share within their stated uncertainty (checked over many seeds: the sigmas are honest), and the
consistency test rejects at its level as often as it should."""

from __future__ import annotations

import numpy as np
import pytest

from tiknee.diagnose import MeasuredData, MeasuredDataError, NoiseModel, parse_measured
from tiknee.diagnose.features import consistency, features, residuals
from tiknee.post.compartments import CompartmentCurves

MOMENTS = np.array([0.0, 2, 4, 6, 8, 10, 12, -2, -4, -6, -8, -10, -12])


def _model(lift_varus=7.0, lift_valgus=9.0, total=350.0):
    """Piecewise-linear compartment curves: each side unloads linearly to zero at its lift-off."""
    m = MOMENTS
    lat = np.where(m >= 0, np.clip(total / 2 * (1 - m / lift_varus), 0, None), total / 2 + 10 * np.abs(m))
    med = np.where(m <= 0, np.clip(total / 2 * (1 + m / lift_valgus), 0, None), total / 2 + 10 * m)
    share = 100 * med / (med + lat)
    return CompartmentCurves(m, np.full(m.shape, 374.0), med, lat, 0.006 * med + 0.5, 0.006 * lat + 0.5, share)


def _measured(curves, noise, rng, scale=1.0):
    values = {}
    for c in ("medial_force", "lateral_force", "medial_peak_pressure", "lateral_peak_pressure"):
        y = scale * np.asarray(getattr(curves, c))
        values[c] = np.clip(y + rng.normal(0.0, noise.sigma(c, y)), 0.0, None)
    return MeasuredData("synthetic", curves.moment_Nm.copy(), values)


@pytest.mark.parametrize("text, culprit", [
    ("moment_Nm,medial_force_exp\n0,abc\n", "line 2: medial_force_exp = 'abc' is not a number"),
    ("moment_Nm,medial_forse_exp\n0,1\n", "unknown column 'medial_forse_exp'"),
    ("moment_Nm,medial_force_exp\n0,-3\n", "a negative force"),
    ("moment_Nm,lateral_pressure_exp\n0,-0.1\n", "a negative pressure"),
    ("moment_Nm,medial_force_exp\n0,\n5,\n", "column medial_force_exp is empty"),
    ("moment_Nm,medial_force_exp\n0,1\n0,2\n", "moment_Nm 0 appears twice"),
    ("moment_Nm,medial_force_exp\n,1\n", "line 2: moment_Nm is empty"),
    ("moment_Nm,medial_force_fe\n0,1\n", "no measured column"),
    ("medial_force_exp\n1\n", "no moment_Nm column"),
    ("moment_Nm,medial_force_exp\n0,1,2\n", "line 2: 3 values, expected 2"),
    ("moment_Nm,medial_force_exp\n0,inf\n", "expected a finite number"),
    ("# only a comment\n", "no header line"),
])
def test_a_bad_measured_file_is_refused_naming_the_culprit(text, culprit):
    with pytest.raises(MeasuredDataError) as exc:
        parse_measured(text, "m.csv")
    assert culprit in str(exc.value) and "\n" not in str(exc.value)


def test_missing_values_and_a_subset_of_curves_are_read():
    data = parse_measured("# c\nmoment_Nm,medial_force_exp,lateral_force_fe\n0,100,5\n3,,7\n-3,nan,8\n", "m.csv")
    assert data.curves == ("medial_force",)
    assert data.moment_Nm.tolist() == [0.0, 3.0, -3.0] and np.isnan(data.values["medial_force"][1:]).all()
    with pytest.raises(MeasuredDataError, match="moments 3 N m are not states"):
        data.check_moments([0.0, -3.0], "base")


def test_the_table5_file_of_the_project_reads():
    from pathlib import Path

    import tiknee.diagnose.measured as m

    data = m.read_measured(Path(m.__file__).parents[1] / "data" / "mootanah2014_table5.csv")
    assert len(data.moment_Nm) == 31 and data.curves == m.CURVES
    assert data.values["medial_force"][list(data.moment_Nm).index(15.0)] == 267.0


def test_the_features_recover_a_hidden_scale_within_their_sigma_over_many_seeds():
    """Measured = 0.7 x model + noise: the force ratios' z against the truth is a unit normal
    (coverage of 2 sigma near 95 %), and the estimate is within 5 % of 0.7."""
    noise, truth = NoiseModel(), 0.7
    model = _model()
    z, est = [], []
    for seed in range(300):
        measured = _measured(model, noise, np.random.default_rng(seed), truth)
        feats = {f.name: f for f in features(measured, model, noise, draws=2)}
        for side in ("medial", "lateral"):
            f = feats[f"force_ratio_{side}"]
            z.append((f.measured - truth) / f.sigma)
            est.append(f.measured)
    z = np.asarray(z)
    assert abs(np.mean(est) - truth) < 0.05 * truth
    assert abs(np.mean(z)) < 0.2, np.mean(z)  # unbiased: weights at the measured values gave -0.69
    assert 0.90 <= np.mean(np.abs(z) < 2) <= 0.99, np.mean(np.abs(z) < 2)
    assert 0.7 < np.std(z) < 1.3


def test_lift_off_share_and_slope_are_found_where_the_model_puts_them():
    """Without scaling, the measured lift-off moments and share straddle the model's: over many
    seeds their z is centred and the stated sigma covers the truth as often as a 68 % interval
    should (a lift-off of sampled states jumps by a whole step when a state crosses the threshold,
    so its scatter is not normal: coverage is the test, not the spread)."""
    noise = NoiseModel()
    model = _model(lift_varus=7.0, lift_valgus=9.0)
    exact = {f.name: f.model for f in features(_measured(model, NoiseModel(1e-12, 1e-12, 1e-12, 1e-12),
                                                         np.random.default_rng(0)), model, noise)}
    # the lateral force falls to 1 % of 374 N between the 6 and 8 N m states (25 N, then 0 N):
    # interpolated linearly between them, as the sensor's states are
    g6, g8 = 175 * (1 - 6 / 7) - 3.74, 0.0 - 3.74
    assert exact["lift_off_varus"] == pytest.approx(6 + 2 * g6 / (g6 - g8), rel=1e-9)
    assert exact["medial_share_0"] == pytest.approx(50.0)
    zs = {k: [] for k in ("lift_off_varus", "lift_off_valgus", "medial_share_0")}
    for seed in range(120):
        feats = {f.name: f for f in features(_measured(model, noise, np.random.default_rng(seed)), model, noise)}
        for k in zs:
            if feats[k].z is not None:
                zs[k].append(feats[k].z)
    for k, v in zs.items():
        v = np.asarray(v)
        assert len(v) > 100, k
        covered = np.mean(np.abs(v) < 1)
        assert abs(np.median(v)) < 0.35 and 0.55 <= covered <= 0.9, (k, np.median(v), covered)
        assert np.mean(np.abs(v) < 2) > 0.85, (k, np.mean(np.abs(v) < 2))


def test_the_consistency_test_rejects_at_its_level_under_noise_alone_and_always_under_a_scale():
    noise, model = NoiseModel(), _model()
    p = [consistency(residuals(_measured(model, noise, np.random.default_rng(s)), model, noise))["p"]
         for s in range(300)]
    assert 0.01 <= np.mean(np.asarray(p) < 0.05) <= 0.11  # the clip at 0 N lowers chi^2 a little
    scaled = consistency(residuals(_measured(model, noise, np.random.default_rng(1), 0.8), model, noise))
    assert scaled["p"] < 1e-6


def test_the_noise_model_parses_and_refuses():
    assert NoiseModel.parse("force_rel=0.05,pressure_abs=0.2") == NoiseModel(force_rel=0.05, pressure_abs=0.2)
    for text, culprit in (("force=0.1", "expected name=value"), ("force_rel=x", "'x' is not a number"),
                          ("force_rel=-1", "expected a finite number >= 0"),
                          ("force_rel=0,force_abs=0", "both 0")):
        with pytest.raises(ValueError, match=culprit):
            NoiseModel.parse(text)
