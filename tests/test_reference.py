"""Rest-to-rest reference: end points, continuity at joins, analytic derivatives."""
from math import factorial

import numpy as np
import pytest
from numpy.polynomial import polynomial as P

from controller.reference import Schedule, paper_schedule, rest_to_rest_coefficients


def test_degree_13_polynomial_of_the_notes():
    c = rest_to_rest_coefficients(6)
    want = np.zeros(14)
    want[7:] = [1716, -9009, 20020, -24024, 16380, -6006, 924]
    np.testing.assert_array_equal(c, want)


@pytest.mark.parametrize("order", [0, 1, 2, 4, 6, 10])
def test_end_conditions(order):
    c = rest_to_rest_coefficients(order)
    assert P.polyval(0.0, c) == 0.0
    assert P.polyval(1.0, c) == pytest.approx(1.0, abs=1e-12)
    d = c
    for i in range(1, order + 1):
        d = P.polyder(d)
        assert P.polyval(0.0, d) == 0.0
        scale = max(1.0, float(np.abs(d).max()))
        assert abs(P.polyval(1.0, d)) < 1e-12 * scale, i
    # the next derivative does not vanish: the order is exact
    d = P.polyder(d)
    assert abs(P.polyval(0.0, d)) > 0.5


def test_paper_schedule_values():
    s = paper_schedule()
    t = np.array([0.0, 1.0, 2.5, 4.0, 4.5, 5.0, 6.5, 8.0, 10.0])
    out = s.evaluate(t, 6)
    np.testing.assert_allclose(out[:, 0], [6, 6, 4, 2, 2, 2, 4, 6, 6], atol=1e-12)
    assert out.shape == (9, 7)
    # holds have zero derivatives; the midpoints have the symmetric peak velocity
    np.testing.assert_array_equal(out[[0, 1, 3, 4, 5, 7, 8], 1:], 0.0)
    vmax = 4.0 / 3.0 * P.polyval(0.5, P.polyder(rest_to_rest_coefficients(6)))
    assert out[2, 1] == pytest.approx(-vmax, rel=1e-12)
    assert out[6, 1] == pytest.approx(vmax, rel=1e-12)


@pytest.mark.parametrize("order", [6, 10])
def test_every_derivative_continuous_at_joins(order):
    s = Schedule(((1.0, 4.0, 6.0, 2.0), (5.0, 8.0, 2.0, 6.0)), order=order)
    eps = 1e-7
    for tj in (1.0, 4.0, 5.0, 8.0):
        left, right = s.evaluate([tj - eps, tj + eps], order)
        for i in range(order + 1):
            # the first non-vanishing derivative is order+1, so F^(i) ~ eps^(order+1-i)
            scale = 4.0 / 3.0 ** i * factorial(2 * order + 1) * eps ** (order + 1 - i)
            assert abs(left[i] - right[i]) <= 1e-9 + scale, (tj, i)


def test_derivatives_against_finite_differences():
    s = paper_schedule()
    t = np.linspace(1.2, 3.8, 9)
    h = 1e-5
    f = s.evaluate(t, 7)
    fp, fm = s.evaluate(t + h, 7), s.evaluate(t - h, 7)
    for i in range(7):
        fd = (fp[:, i] - fm[:, i]) / (2 * h)
        np.testing.assert_allclose(fd, f[:, i + 1], rtol=1e-6, atol=1e-6 * np.abs(f[:, i + 1]).max())


def test_grid_shape_and_times():
    s = paper_schedule()
    g = s.grid(0.0, 1e-3, 10000, 6)
    assert g.shape == (10001, 7)
    np.testing.assert_allclose(g[4000:5001, 0], 2.0, atol=1e-12)
    np.testing.assert_allclose(g[2500], s.evaluate(2.5, 6)[0], rtol=1e-12)


def test_validation_errors():
    with pytest.raises(ValueError, match=r"segments\[1\]: t_start = 3.0 must be >= t_end"):
        Schedule(((1.0, 4.0, 6.0, 2.0), (3.0, 8.0, 2.0, 6.0)))
    with pytest.raises(ValueError, match=r"segments\[0\]: t_end must be > t_start"):
        Schedule(((4.0, 1.0, 6.0, 2.0),))
    with pytest.raises(ValueError, match=r"F_from = 3.0 must equal F_to of segments\[0\] = 2.0"):
        Schedule(((1.0, 4.0, 6.0, 2.0), (5.0, 8.0, 3.0, 6.0)))
    with pytest.raises(ValueError, match="at least one segment"):
        Schedule(())
    with pytest.raises(ValueError, match="order must be an integer >= 0"):
        Schedule(((1.0, 4.0, 6.0, 2.0),), order=-1)
