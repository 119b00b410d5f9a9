"""Golden trajectories: `cosim run --backend inprocess` gives the recorded ``y``, ``u``, ``sigma``.

``tests/data/golden_trajectories.npz`` holds, for every variant below, the SHA-256 of the
float64 columns ``y1..yN, u, sigma`` of ``results.csv`` at every step and those columns at every
10th step; for the paper run (law (28), ``backward1``) it holds every step. It is written by
``python tests/test_golden.py --record [VARIANT ...]`` (with this tree first on ``PYTHONPATH``).

**Every variant here is CPU-independent, by its arithmetic** (issue 27), so its expectation is
its digest, bit for bit, on any x86-64 processor. The plant's step has a fixed summation order
and no fused multiply-add (issue 11); the controller computes everything that enters its
trajectory with :mod:`controller.ordered` (products summed in a written order with element-wise
numpy and plain floats, LU in plain floats), never with BLAS, whose kernel the CPU picks
(``tests/test_ordered.py`` checks that no BLAS call is left on these variants' path). None is
recorded as a band. ``benchmarks/cpu_independence.md`` shows how to check it against OpenBLAS's
kernels one by one (``OPENBLAS_CORETYPE``, by hand: tests leave that variable alone).

Where each recording comes from:

- ``paper``, ``sign-backward1``, ``sign-backward2``, ``boundary_layer-backward2``,
  ``equivalent-standard-backward2`` and the three adaptive runs: recorded before the controller's
  pipeline was composed from one object per stage (issue 13), on a Xeon whose OpenBLAS summed
  the reference terms as :func:`controller.ordered.lane_dot` now does, but with one fused
  multiply-add in the tail (58 of the paper's 10001 terms round differently without it). They
  are unchanged: the paper run gives the bits it has always given, now on every CPU by
  construction.
- The observer variants (``*-observer``, ``robustness``) and the equivalent-control variants
  (``equivalent-backward1``, ``equivalent-backward2``, ``equivalent-reach-backward1``):
  re-recorded in issue 27, when the observer's gain (Riccati doubling and the gain's inverse by
  LU in plain floats), its composed map and per-step product (summed in order), and the
  equivalent control's reference terms (:func:`~controller.ordered.lane_dot` on 7 weights, where
  the Xeon's kernel used fused multiply-adds) moved to fixed-order arithmetic. Before
  re-recording they were within 1.4e-11 (observer variants, ``robustness``) and 6.4e-10
  (equivalent control, relative to each column's largest value) of the old recording, except
  ``boundary_layer-observer``, whose law (28) chatters: it moved by 2 N in u with the same
  tracking (max |e| after 2 s 2.786e-3 m against 2.764e-3 m, TV(u) on [8.5, 10] s 1.46e4 N
  both). Those had been re-recorded once before, in issue 14, when the Riccati solution left
  scipy.

A run is bit-identical to its recording, except the variants listed in ``MOVED``, which
evaluate the same equations with other roundings than when they were recorded (issue 13): their
positions stay within ``1e-12`` and their ``u`` and ``sigma`` within ``1e-9`` of the recording,
relative to each column's largest value (at least 1), at every stored step; they too give the
same bits on every CPU.
"""
from __future__ import annotations

import hashlib
import sys
from pathlib import Path

import numpy as np
import pytest

GOLDEN = Path(__file__).parent / "data" / "golden_trajectories.npz"
ROOT = Path(__file__).resolve().parents[1]
EVERY = 10  # decimation of the stored samples
TOL_POSITIONS = 1e-12
# the adaptive variant's gain from the positions to u is about 1e4 N/m: a rounding-level
# difference of the positions (1e-12 m) comes out 1e4 times larger in u (and in sigma)
TOL_INPUT = 1e-9

# name -> (scenario file or None for the paper's loop, --set overrides)
VARIANTS = {
    "paper": (None, ()),
    "sign-backward1": (None, ("controller.law=sign",)),
    "sign-backward2": (None, ("controller.law=sign", "controller.estimator=backward2")),
    "sign-observer": (None, ("controller.law=sign", "controller.estimator=observer")),
    "boundary_layer-backward2": (None, ("controller.estimator=backward2",)),
    "boundary_layer-observer": (None, ("controller.estimator=observer",)),
    "equivalent-backward1": (None, ("controller.law=equivalent",)),
    "equivalent-backward2": (None, ("controller.law=equivalent", "controller.estimator=backward2")),
    "equivalent-observer": (None, ("controller.law=equivalent", "controller.estimator=observer")),
    "equivalent-reach-backward1": (None, ("controller.law=equivalent", "controller.reach_rate=10.0")),
    "equivalent-reach-observer": (None, ("controller.law=equivalent", "controller.reach_rate=10.0",
                                         "controller.estimator=observer")),
    "equivalent-standard-backward2": (None, ("controller.law=equivalent", "controller.gains_form=standard",
                                             "controller.estimator=backward2")),
    "adaptive-backward1": ("scenarios/adaptive.toml", ()),
    "adaptive-backward2": ("scenarios/adaptive.toml", ("controller.estimator=backward2",)),
    "adaptive-nominal": ("scenarios/adaptive.toml", ("plant.m_c=0.1", "plant.k=1.0")),
    "robustness": ("scenarios/robustness.toml", ()),
}
# variants whose arithmetic changed order in issue 13 (smooth laws: no relay): the adaptive
# variant's law is EquivalentControlLaw's, u_eq - (W_r/b) sat - (lambda_r/b) sigma, where it
# had (b u_eq - W_r sat - lambda_r sigma) / b, and its velocities are sum_l (s_l/h) y_(n-l)
MOVED = frozenset({"adaptive-backward1", "adaptive-backward2", "adaptive-nominal"})


def run_variant(name: str, out: Path) -> np.ndarray:
    """Rows ``[y1..yN, u, sigma]`` of ``results.csv`` from ``cosim run --backend inprocess``."""
    from cosim.cli import main

    scenario, sets = VARIANTS[name]
    argv = ["run"] + ([str(ROOT / scenario)] if scenario else [])
    argv += ["--backend", "inprocess", "--no-figures", "--no-companion", "--out", str(out)]
    for s in sets:
        argv += ["--set", s]
    assert main(argv) == 0, name
    with open(out / "results.csv") as f:
        header = [h.strip('"') for h in f.readline().strip().split(",")]
        data = np.loadtxt(f, delimiter=",", ndmin=2)
    cols = [i for i, h in enumerate(header) if h.startswith("y")] + [header.index("u"), header.index("sigma")]
    return np.ascontiguousarray(data[:, cols])


def digest(rows: np.ndarray) -> str:
    """SHA-256 of the float64 bytes of ``rows``."""
    return hashlib.sha256(np.ascontiguousarray(rows, dtype="<f8").tobytes()).hexdigest()


def record(out_root: Path, names=None) -> None:
    """Run the variants ``names`` (all by default) and write them into :data:`GOLDEN`.

    Only when a change is meant to move them; the other variants' recordings are kept.
    """
    data = {}
    if names and GOLDEN.exists():
        with np.load(GOLDEN) as z:
            data = {k: z[k] for k in z.files}
    for name in names or VARIANTS:
        rows = run_variant(name, out_root / name)
        data[f"{name}.digest"] = np.array(digest(rows))
        data[f"{name}.samples"] = rows[::EVERY]
        if name == "paper":
            data[f"{name}.rows"] = rows
    GOLDEN.parent.mkdir(exist_ok=True)
    np.savez_compressed(GOLDEN, **data)


@pytest.fixture(scope="module")
def golden():
    with np.load(GOLDEN) as z:
        return {k: z[k] for k in z.files}


@pytest.mark.parametrize("name", list(VARIANTS))
def test_trajectory_is_the_recorded_one(name, golden, tmp_path):
    rows = run_variant(name, tmp_path / name)
    old = golden[f"{name}.samples"]
    assert rows[::EVERY].shape == old.shape
    moved = _moved(rows[::EVERY], old)
    n = old.shape[1] - 2  # positions, then u and sigma
    if name not in MOVED:
        assert digest(rows) == str(golden[f"{name}.digest"]), f"{name} moved by {moved.max():.3g}"
    assert moved[:n].max() <= TOL_POSITIONS, (name, moved)
    assert moved[n:].max() <= (TOL_INPUT if name in MOVED else TOL_POSITIONS), (name, moved)
    if name == "paper":  # the paper run at every step, not only its digest
        np.testing.assert_array_equal(rows, golden["paper.rows"])


def _moved(new: np.ndarray, old: np.ndarray) -> np.ndarray:
    """Largest difference per column, relative to the column's largest recorded value (at least 1)."""
    scale = np.maximum(1.0, np.abs(old).max(axis=0))
    return np.max(np.abs(new - old), axis=0) / scale


if __name__ == "__main__":  # python tests/test_golden.py --record [VARIANT ...]
    import tempfile

    names = sys.argv[2:]
    if sys.argv[1:2] != ["--record"] or not set(names) <= set(VARIANTS):
        sys.exit("usage: python tests/test_golden.py --record [VARIANT ...]")
    with tempfile.TemporaryDirectory() as tmp:
        record(Path(tmp), names)
    print(f"wrote {GOLDEN} ({GOLDEN.stat().st_size} bytes)")
