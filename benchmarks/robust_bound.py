"""What no controller can do: a lower bound on the tracking error a force causes, with the input bounded.

``python benchmarks/robust_bound.py [--h 0.01] [--ratio 1.3] [--sines]`` prints, for each plant of issue 25's
box, the smallest max |e| that *any* input sequence can reach after a step of +/-0.02 N on mass 3, the
output's (from 2, 4.5 or 7 s), while |u| stays within 1.3x the true feedforward's peak, the bound of
issue 25's table (docs/robust.md, section 7); with ``--sines``, the same for its sines.

The bound is a linear program. The plant is linear, so along the paper's reference the input is the
true flat feedforward ``u*(t)`` (the plant's own parameters, eq. (10)) plus a correction ``du``, and the
output's deviation ``dx`` obeys the exact zero-order-hold steps of the plant
(:class:`plant_fmu.cable_model.ZohStepper`) driven by ``du`` and the force ``f`` alone, so

    min_{du, t} t   s.t.  dx_(j+1) = A_d dx_j + B_d du_j + D_d f_j,  dx_0 = 0,
                          -t <= e_j = F(dx_j) <= t,   -limit <= u*_j + du_j <= limit     (every sample of the window)

``e`` is the part of the error the force and ``du`` make: ``u*`` held over each step leaves an
oscillation of its own (2 mm at h = 1e-3 s, undamped), which a controller also has to remove, and which
vanishes as ``h -> 0``; leaving it out keeps the bound a bound. The controller this bounds knows the
force, its start and its whole future, has no noise, and its input
changes every ``h`` (a finer ``h`` can only lower the bound: at 0.01, 0.005 and 0.002 s it agrees to
three digits). A real controller, which must first see the force in noisy positions, does worse.
"""
from __future__ import annotations

import argparse
import itertools
import math

import numpy as np
from scipy import sparse
from scipy.optimize import linprog

from controller import paper_schedule
from controller.flatness import FlatnessModel
from plant_fmu.cable_model import CableParams, ZohStepper
from robust_cases import SINES  # the table's sines: 0.05 to 0.5 Hz

#: issue 25's box, the peak target (a ratio to the true feedforward's peak) and its step case
PLANTS = list(itertools.product((0.07, 0.1, 0.13), (0.7, 1.0, 1.3)))
PEAK_RATIO = 1.3
STEP_AMPLITUDES, STEP_STARTS = (0.02, -0.02), (2.0, 4.5, 7.0)


def feedforward(plant: CableParams, h: float, stop: float = 10.0) -> np.ndarray:
    """``u*(t_j)``, the true plant's flat feedforward (10) on the paper's reference, ``t_j = j h`` up to ``stop``."""
    ref = paper_schedule().grid(0.0, h, int(round(stop / h)), 2 * plant.n)
    return FlatnessModel(plant).parametrisation(ref[:, 0::2])[1]


def lower_bound(plant: CableParams, force, mass: int, start: float, limit: float, h: float = 0.01,
                window: float = 3.0, stop: float = 10.0) -> tuple[float, np.ndarray]:
    """``(min max |e|, the input doing it)`` over ``[start, start + window]``: the linear program above.

    ``force(t)`` [N] acts on ``mass`` (1-based) from ``start``, held over each step; ``e`` is the output's
    (``F = y_N``) deviation from where ``u*`` alone takes it, counted at the samples after ``start``;
    ``|u| <= limit``.
    The returned input is the whole ``u`` (``u* + du``) on those samples.
    """
    n = plant.n
    m = 2 * n
    Ad, Bd, Dd, _ = ZohStepper(plant).matrices(h)
    first = int(round(start / h))
    K = min(int(round(window / h)), int(round(stop / h)) - first)
    if K < 1:
        raise ValueError(f"lower_bound: the window [{start}, {start + window}] s holds no step before {stop} s")
    f = np.array([force(start + j * h) for j in range(K)], dtype=float)
    u_star = feedforward(plant, h, stop)[first:first + K]
    # variables [dx_1 .. dx_K (m each), du_0 .. du_(K-1), t]: the deviation's dynamics as sparse equalities
    # dx_(j+1) - Ad dx_j - Bd du_j = Dd f_j (dx_0 = 0), well conditioned where the Toeplitz form is not
    nx, nu = K * m, K
    dyn = sparse.kron(sparse.eye(K), sparse.eye(m)) - sparse.kron(sparse.eye(K, k=-1), sparse.csr_matrix(Ad))
    A_eq = sparse.hstack([dyn, -sparse.kron(sparse.eye(K), sparse.csr_matrix(Bd[:, None])),
                          sparse.csr_matrix((nx, 1))])
    b_eq = np.kron(f, Dd[:, mass - 1])
    # e_(j+1) = F of dx_(j+1), in mm (t too): the program is better scaled
    pick = sparse.kron(sparse.eye(K), sparse.csr_matrix(1e3 * np.eye(m)[n - 1:n]))
    t_col = -sparse.csr_matrix(np.ones((K, 1)))
    zeros_u = sparse.csr_matrix((K, nu))
    A_ub = sparse.vstack([sparse.hstack([pick, zeros_u, t_col]), sparse.hstack([-pick, zeros_u, t_col])])
    cost = np.zeros(nx + nu + 1)
    cost[-1] = 1.0
    for method in ("highs-ds", "highs-ipm"):  # the dual simplex; should it fail, the interior point
        res = linprog(cost, A_ub=A_ub.tocsc(), b_ub=np.zeros(2 * K), A_eq=A_eq.tocsc(), b_eq=b_eq,
                      bounds=[(None, None)] * nx + [(-limit - u, limit - u) for u in u_star] + [(0.0, None)],
                      method=method)
        if res.status == 0:
            break
    if res.status != 0:
        raise RuntimeError(f"lower_bound: the linear program failed: {res.message}")
    return 1e-3 * float(res.x[-1]), u_star + res.x[nx:nx + nu]


def peak_limit(plant: CableParams, ratio: float = PEAK_RATIO) -> float:
    """``ratio x`` the peak of the true feedforward ``u*`` on the paper's reference (h = 1e-3 s): the bound on ``|u|``."""
    return ratio * float(np.max(np.abs(feedforward(plant, 1e-3))))


def step_bounds(m_c: float, k: float, h: float, ratio: float = PEAK_RATIO) -> list:
    """Per start of :data:`STEP_STARTS`, the worse sign's bound on the output's mass, ``|u| <=`` :func:`peak_limit`."""
    plant = CableParams(m_c=m_c, k=k)
    limit = peak_limit(plant, ratio)
    return [max(lower_bound(plant, lambda t, a=a: a, plant.n, start, limit, h)[0] for a in STEP_AMPLITUDES)
            for start in STEP_STARTS]


def sine_bounds(m_c: float, k: float, h: float, ratio: float = PEAK_RATIO) -> list:
    """The bound for sines of 0.01 N at each of :data:`SINES` Hz from 2 s on the output's mass, over [2, 10] s."""
    plant = CableParams(m_c=m_c, k=k)
    limit = peak_limit(plant, ratio)
    return [lower_bound(plant, lambda t, f=f: 0.01 * math.sin(2 * math.pi * f * (t - 2.0)), plant.n, 2.0, limit, h,
                        window=8.0)[0] for f in SINES]


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--h", type=float, default=0.01, help="the input's step in the program [s]")
    parser.add_argument("--sines", action="store_true", help="also the sines (a coarser program, h >= 0.02 s)")
    parser.add_argument("--ratio", type=float, default=PEAK_RATIO, help="|u| bound over the true feedforward's peak")
    args = parser.parse_args(argv)
    print(f"Steps of +/-0.02 N on mass 3 (the output's), |u| <= {args.ratio:g}x the true feedforward, "
          f"h = {args.h:g} s\n")
    print("| m_c [kg] | k [N/m] | lower bound on max \\|e\\| [mm], from 2 s | from 4.5 s | from 7 s |")
    print("|---|---|---|---|---|")
    for m_c, k in PLANTS:
        cells = " | ".join(f"{1e3 * b:.2f}" for b in step_bounds(m_c, k, args.h, args.ratio))
        print(f"| {m_c:g} | {k:g} | {cells} |", flush=True)
    if args.sines:
        print(f"\nSines of 0.01 N from 2 s on mass 3, h = {max(args.h, 0.02):g} s\n")
        print("| m_c [kg] | k [N/m] | lower bound on max \\|e\\| [mm], " + " | ".join(f"{f:g} Hz" for f in SINES) + " |")
        print("|---|---|" + "---|" * len(SINES))
        for m_c, k in PLANTS:
            cells = " | ".join(f"{1e3 * b:.2f}" for b in sine_bounds(m_c, k, max(args.h, 0.02), args.ratio))
            print(f"| {m_c:g} | {k:g} | {cells} |", flush=True)


if __name__ == "__main__":
    main()
