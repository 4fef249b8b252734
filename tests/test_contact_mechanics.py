"""Contact against contact-mechanics solutions: Hertz and the bonded thin layer (scenarios/verify_hertz.py).

Tolerances: the issue's 3 % (Hertz peak pressure and radius) and 5 % (thin layer peak pressure and
indentation); force balance 0.5 %. Meshes are coarser than the scenario's default (h_min = 0.6 mm,
a / 6, for Hertz) to keep the suite short; the nodal pressure on a graded mesh already meets the
bounds there (measured: +0.8 % peak, -1.1 % radius at h = 0.7 mm).
"""

import pytest

import verify_hertz


@pytest.mark.slow
def test_hertz_sphere_on_block():
    ref = verify_hertz.hertz()
    out = verify_hertz.run(h_min=0.6)
    assert out["peak_pressure"] == pytest.approx(ref["p0"], rel=0.03)
    assert out["contact_radius"] == pytest.approx(ref["a"], rel=0.03)
    assert out["total_force"] == pytest.approx(verify_hertz.FORCE, rel=0.005)
    assert out["max_penetration"] < 0.01 * 0.6  # a stated fraction (1 %) of the element size


@pytest.mark.slow
def test_sphere_on_bonded_thin_layer():
    out = verify_hertz.run(layer=2.0, h_min=0.4)
    assert out["peak_pressure"] == pytest.approx(5.09, rel=0.05)  # axisymmetric FE reference
    assert out["indentation"] == pytest.approx(0.309, rel=0.05)
    assert out["total_force"] == pytest.approx(verify_hertz.FORCE, rel=0.005)
    assert 2.8 < out["contact_radius"] < 3.51  # reported; Winkler's 3.51 mm overestimates it


def test_hertz_closed_form_gives_the_documented_figures():
    """Johnson's Eq. 4.22 for the verification case: a = 3.79 mm, p0 = 3.32 MPa (the scenario's docstring)."""
    from tiknee.verify.analytic import hertz_sphere_on_half_space

    ref = hertz_sphere_on_half_space(100.0, 20.0, 25.0, 0.3)
    assert ref["a"] == pytest.approx(3.79, abs=0.005) and ref["p0"] == pytest.approx(3.32, abs=0.005)
    assert ref["p0"] * 2.0 / 3.0 * 3.141592653589793 * ref["a"] ** 2 == pytest.approx(100.0)  # F = 2/3 p0 pi a^2
