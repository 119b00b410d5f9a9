"""Surface gains, surface and laws."""
import numpy as np
import pytest

from controller.smc import (
    BoundaryLayerLaw,
    EquivalentControlLaw,
    SignLaw,
    SlidingSurface,
    equivalent_control,
    equivalent_control_combination,
    kappa_from_coefficients,
    kappa_from_roots,
    kappa_printed,
    kappa_standard,
)
from controller.flatness import FlatnessModel
from plant_fmu.cable_model import CableParams


def test_printed_gains_31():
    assert kappa_printed(5.0, 5.0, 1.0) == pytest.approx((15, 125, 625, 1875, 3125), rel=1e-14)


def test_standard_gains_are_s_plus_5_to_the_5():
    assert kappa_standard(5.0, 5.0, 1.0) == pytest.approx((25, 250, 1250, 3125, 3125), rel=1e-14)


@pytest.mark.parametrize("n", [1, 2, 5])
def test_general_order(n):
    assert len(kappa_printed(n=n)) == 2 * n - 1
    roots = -np.arange(1.0, 2 * n)
    np.testing.assert_allclose(kappa_from_roots(roots), np.poly(roots)[1:], rtol=1e-12)


def test_roots_with_conjugate_pairs():
    kappa = kappa_from_roots([-1 + 2j, -1 - 2j, -3])
    np.testing.assert_allclose(kappa, [5, 11, 15], rtol=1e-12)  # (s^2+2s+5)(s+3)


def test_rejections():
    with pytest.raises(ValueError, match=r"kappa: polynomial s\^2 \+ -1 s \+ 2 is not Hurwitz \(roots"):
        kappa_from_coefficients([-1.0, 2.0])
    with pytest.raises(ValueError, match="kappa: polynomial .* is not Hurwitz"):
        kappa_from_coefficients([1.0, 2.0, 3.0])  # Routh: 1*2 < 3
    with pytest.raises(ValueError, match="roots: every root must have a negative real part"):
        kappa_from_roots([-1.0, 0.0])
    with pytest.raises(ValueError, match="conjugate pairs"):
        kappa_from_roots([-1 + 1j, -2.0])
    with pytest.raises(ValueError, match="W must be finite and > 0, got 0.0"):
        BoundaryLayerLaw(W=0.0)
    with pytest.raises(ValueError, match="mu must be finite and >= 0, got -1e-05"):
        BoundaryLayerLaw(mu=-1e-5)
    with pytest.raises(ValueError, match="W must be finite and > 0, got -5.0"):
        SignLaw(W=-5.0)
    with pytest.raises(ValueError, match="W_r must be finite and > 0, got nan; mu_r must be finite and > 0, got 0"):
        EquivalentControlLaw(W_r=float("nan"), mu_r=0)
    with pytest.raises(ValueError, match="omega must be finite and > 0"):
        kappa_printed(omega=-5.0)


def test_surface_24_with_e_equal_F_minus_Fstar():
    s = SlidingSurface(kappa_printed())
    F = np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    F_ref = np.array([0.5, 1.0, 1.0, 2.0, 1.0, 1.0, 99.0])
    e = F - F_ref[:6]
    want = e[5] + 15 * e[4] + 125 * e[3] + 625 * e[2] + 1875 * e[1] + 3125 * e[0]
    assert s.sigma(F, F_ref) == pytest.approx(want, rel=1e-14)
    # (26): the known part of sigma' (kappa_4 on e'', kappa_5 on e', the corrected psi)
    want_dot = 15 * e[5] + 125 * e[4] + 625 * e[3] + 1875 * e[2] + 3125 * e[1]
    assert s.sigma_dot_known(F, F_ref) == pytest.approx(want_dot, rel=1e-14)


def test_laws_27_28():
    b = 1000.0
    sign = SignLaw(5000.0)
    assert sign(0.3, 0.0, b) == -5.0 and sign(-1e-9, 0.0, b) == 5.0 and sign(0.0, 0.0, b) == 0.0
    bl = BoundaryLayerLaw(5000.0, 5e-4)
    assert bl(5e-4, 0.0, b) == pytest.approx(-2.5, rel=1e-14)
    assert bl(-1.0, 0.0, b) == pytest.approx(5.0 / (1 + 5e-4), rel=1e-14)
    assert BoundaryLayerLaw(5000.0, 0.0)(0.0, 0.0, b) == 0.0
    # (27) and (28) use no equivalent control: u_eq does not change them
    assert bl(0.3, 123.0, b) == bl(0.3, 0.0, b) and sign(0.3, 123.0, b) == -5.0
    assert not SignLaw.uses_equivalent_control and not BoundaryLayerLaw.uses_equivalent_control
    assert EquivalentControlLaw.uses_equivalent_control


def test_equivalent_control_makes_sigma_dot_the_switching_term():
    p = CableParams()
    flat, surf = FlatnessModel(p), SlidingSurface(kappa_printed())
    law = EquivalentControlLaw(W_r=50.0, mu_r=0.1)
    rng = np.random.default_rng(4)
    y, v = rng.normal(size=3), rng.normal(size=3)
    F = flat.derivatives(y, v)
    F_ref = rng.normal(size=7)
    sigma = surf.sigma(F, F_ref)
    u = law(sigma, equivalent_control(flat, surf, F, F_ref), flat.b)
    # sigma' = e^(6) + known part, e^(6) = F^(6)(y, u) - F*^(6)  (eq. (26))
    sigma_dot = flat.highest_derivative(y, u) - F_ref[6] + surf.sigma_dot_known(F, F_ref)
    sat = np.clip(sigma / 0.1, -1, 1)
    assert sigma_dot == pytest.approx(-50.0 * sat, rel=1e-9, abs=1e-9)
    # on the reference, u_eq is the flat feedforward (10)
    F_on = np.append(F_ref[:6], 0.0)
    u_ff = flat.parametrisation(F_ref[0::2])[1]
    assert equivalent_control(flat, surf, F_on[:6], F_ref) == pytest.approx(u_ff, rel=1e-12)


def test_combinations_read_as_their_formulas():
    flat, surf = FlatnessModel(CableParams()), SlidingSurface(kappa_printed())
    rng = np.random.default_rng(6)
    F, F_ref = rng.normal(size=6), rng.normal(size=7)
    e = F - F_ref[:6]
    # sigma = c . e (24); u_eq = (F*^(6) - delta(F) - sigma_dot_known) / b (26)
    assert surf.combination(F, F_ref) == pytest.approx(surf.weights @ e, rel=1e-12)
    z = equivalent_control_combination(surf, flat.a, flat.d, flat.b)
    want = (F_ref[6] - flat.delta(F[0::2]) - surf.rate_weights @ e) / flat.b
    assert z(F, F_ref) == pytest.approx(want, rel=1e-12)
    np.testing.assert_array_equal(surf.rate_weights, np.append(0.0, surf.weights[:-1]))
    with pytest.raises(ValueError, match="expected at least 6 and 7 derivatives, got 6 and 6"):
        z(F, F_ref[:6])
