"""Every form of the plant step against its one definition, :func:`plant_fmu.cable_core.step_into`.

The numpy front (the in-process backend's :class:`CableModel`, :class:`ZohStepper`) must
be bit-identical to it; the observer's prediction, which sums in BLAS order, within
1e-15 of the state's size. The definition itself must import nothing beyond the
standard library, because the self-contained FMU carries no numpy.
"""
import array
import json
import subprocess
import sys
import warnings
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

from controller.estimators import KalmanObserver
from plant_fmu import cable_core
from plant_fmu.cable_model import CableModel, CableParams, ZohStepper

PLANT_DIR = Path(cable_core.__file__).parent
STEPS = (1e-4, 1e-3, 2.5e-3, 1e-2, 0.37)


def _defined_step(phi, x, u, d, n):
    """``phi z`` by the definition, with ``z = [x, u, d, 1]``."""
    z = [float(v) for v in x] + [float(u)] + ([0.0] * n if d is None else [float(v) for v in d]) + [1.0]
    out = [0.0] * cable_core.ROWS(n)
    assert cable_core.step_into(phi, z, out, cable_core.ROWS(n), cable_core.WIDTH(n))
    return np.array(out)


def _bits(a):
    return np.asarray(a, dtype=np.float64).view(np.int64)


def test_the_definition_imports_only_the_standard_library():
    # an isolated interpreter (no site, no user paths) whose only extra path is plant_fmu
    probe = ("import sys; sys.path[:0] = [sys.argv[1]]; import cable_core, json; "
             "cable_core.propagator(cable_core.CableParams(), 1e-3); "
             "print(json.dumps(sorted(sys.modules)))")
    out = subprocess.run([sys.executable, "-I", "-S", "-c", probe, str(PLANT_DIR)],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    loaded = set(json.loads(out.stdout))
    assert not {m for m in loaded if m.split(".")[0] in ("numpy", "scipy", "plant_fmu", "cable_model")}
    assert {"math", "numbers", "dataclasses"} <= loaded


@pytest.mark.parametrize("n, c", [(1, 0.0), (3, 0.0), (3, 0.3), (7, 0.1), (40, 0.05)])
def test_numpy_steps_are_bit_identical_to_the_definition(n, c):
    p = CableParams(n=n, c=c)
    rng = np.random.default_rng(n)
    steps = STEPS if n < 40 else STEPS[:2]  # a propagator of 40 masses takes some 0.2 s
    phis = {h: cable_core.propagator(p, h) for h in steps}
    model = CableModel(p)
    stepper = model.stepper
    for k in range(400):
        if k % 20 == 0:
            # a state of mixed magnitudes, so that roundings differ between summation orders
            model.x[:] = rng.normal(size=2 * n) * 10.0 ** rng.uniform(-4, 4, size=2 * n)
        h = steps[rng.integers(len(steps))]
        u = float(rng.normal() * 10.0 ** rng.uniform(-3, 3))
        d = rng.normal(size=n) if rng.random() < 0.5 else None
        x = model.x.copy()
        want = _defined_step(phis[h], x, u, d, n)
        assert np.array_equal(_bits(stepper.step(x, u, h, d)), _bits(want))
        assert np.array_equal(_bits(model.step(u, h, d)), _bits(want))


def test_the_numpy_propagator_is_the_definitions():
    p = CableParams(n=4, c=0.2)
    for h in STEPS:
        want = np.array(cable_core.propagator(p, h)).reshape(8, 14)
        assert np.array_equal(_bits(ZohStepper(p).phi(h)), _bits(want))


def test_the_definition_accepts_lists_arrays_and_memoryviews_alike():
    n = 3
    phi = cable_core.propagator(CableParams(n=n), 1e-2)
    z = [3.0, 5.0, 6.1, 0.1, 0.0, -0.2, 0.4, 0.3, 0.0, -0.1, 1.0]
    out_list = [0.0] * 6
    assert cable_core.step_into(phi, z, out_list, 6, 11)
    z_mv = memoryview(bytearray(8 * 11)).cast("d")
    z_mv[:] = array.array("d", z)
    out_mv = memoryview(bytearray(8 * 6)).cast("d")
    out_arr = array.array("d", [0.0] * 6)
    assert cable_core.step_into(phi, z_mv, out_mv, 6, 11)
    assert cable_core.step_into(phi, array.array("d", z), out_arr, 6, 11)
    assert _bits(out_list).tolist() == _bits(out_mv.tolist()).tolist() == _bits(out_arr.tolist()).tolist()


def test_an_absurd_step_gives_a_non_finite_propagator_that_the_step_reports():
    p = CableParams()
    phi = cable_core.propagator(p, 1e200)
    assert len(phi) == 6 * 11 and not all(np.isfinite(phi))
    out = [0.0] * 6
    assert cable_core.step_into(phi, [3.0, 5.0, 6.0, 0, 0, 0, 0.1, 0, 0, 0, 1.0], out, 6, 11) is False
    assert not np.isfinite(cable_core.expm([[float("nan"), 0.0], [0.0, 1.0]])).any()
    # the numpy step: non-finite too, without warnings
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert not np.isfinite(CableModel(p).step(0.1, 1e200)).all()


def test_step_sizes_an_ulp_apart_share_one_propagator():
    p = CableParams()
    h = 0.1 - 0.09  # 0.010000000000000009
    assert h != 1e-2 and cable_core.step_key(h) == 1e-2
    assert cable_core.propagator(p, h) == cable_core.propagator(p, 1e-2)
    assert np.array_equal(ZohStepper(p).phi(h), ZohStepper(p).phi(1e-2))


def test_the_observers_prediction_matches_the_definition():
    # with a zero gain the estimate is the prediction Ad x + Bd u + Gd
    p = CableParams(n=3, c=0.1)
    h = 1e-3
    phi = cable_core.propagator(p, h)
    obs = KalmanObserver(p, h)
    obs.K = np.zeros_like(obs.K)
    y0 = np.array(cable_core.equilibrium(p, 6.0)[0]) + [0.01, -0.02, 0.03]
    obs.reset(y0)
    obs.update(y0)
    for u in np.linspace(-1.0, 2.0, 50):
        want = _defined_step(phi, obs.state, u, None, 3)
        obs.update(want[:3] + 1.0, u_prev=float(u))
        assert np.max(np.abs(obs.state - want)) <= 1e-15 * np.max(np.abs(want))


@pytest.mark.parametrize("kw", [{"n": np.int64(3)}, {"m_c": np.float32(0.1)}, {"k": np.int64(2)},
                                {"c": Fraction(1, 10)}, {"g": np.float64(9.81)}])
def test_numpy_scalars_are_valid_parameters(kw):
    assert CableParams(**kw).problems() == []


@pytest.mark.parametrize("kw, word", [({"n": True}, "n"), ({"m_c": True}, "m_c"), ({"n": 3.0}, "n"),
                                      ({"k": "1"}, "k"), ({"c": np.float64("inf")}, "c")])
def test_bools_strings_and_floats_for_n_are_invalid(kw, word):
    problems = CableParams(**kw).problems()
    assert len(problems) == 1 and problems[0].startswith(word)
