"""The exported system (:mod:`cosim.loop.system_export`) run by a C++ co-simulation engine, with no Python master.

Backend ``libcosim-ssp`` runs it in libcosim (:func:`run_system`); :class:`EcosSystem` and
:func:`ecos_cli` run it in Ecos (tests, benchmarks). libcosim's fixed-step master steps the plant FMU and the controller FMU over
``[t_n, t_n+1)`` on the inputs they hold at ``t_n`` and then moves outputs to inputs, so
the controller's output reaches the plant one step later: the run is ``cosim run --set
simulation.input_delay=1`` of the same scenario. After the engine's step ``n`` (from ``t_n``)
it reads

- ``plant.y_i``, ``plant.v_i``: the state at ``t_n+1``;
- ``plant.u``: the input the plant held over ``[t_n, t_n+1)`` (``initial.u`` for ``n = 0``);
- ``controller.u``, ``controller.sigma``, ``controller.F_ref``: computed from ``y(t_n)``. The
  FMU's ``u`` is the actuator's output ``u_act[n]``: it is ``RunResult.u_cmd`` where
  ``[actuator]`` sets no limit (then the two are equal) and ``u_cmd`` is ``None`` otherwise.

Row ``steps`` (the next command, and the input that would be held next, as in
:func:`cosim.loop.master.run_loop`) takes one step more, whose plant state is dropped.
"""
from __future__ import annotations

import math
import tempfile
import time
from pathlib import Path

import numpy as np

from ..errors import CosimError, ScenarioError
from .system_export import CONTROLLER, PARAMETER_SET, PLANT, export_problems, export_system
from .master import RunResult, polled_loop
from .signals import reference_grid, time_grid

BACKEND = "libcosim-ssp"


class LibcosimSystem:
    """A system file (``.ssp``, SSP folder or ``.ssd``, or ``OspSystemStructure.xml``) in libcosim.

    ``step()`` advances one communication step; ``reader(instance, names)`` reads values
    through a last-value observer. It shows an input as the value held over the step just
    taken (``inputs_ahead = False``).
    """

    inputs_ahead = False

    def __init__(self, path: str | Path, step: float):
        try:
            from libcosimpy.CosimExecution import CosimExecution
            from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
            from libcosimpy.CosimObserver import CosimObserver
            from libcosimpy._internal import get_last_error_message
        except ImportError:
            raise CosimError(f"backend {BACKEND} needs libcosimpy: pip install 'cable-cosim[libcosim]'") from None
        path = Path(path)
        log_output_level(CosimLogLevel.WARNING)
        try:
            if path.name.endswith(".xml"):
                self.execution = CosimExecution.from_osp_config_file(str(path))
            else:  # the step size given: the SSD's algorithm annotation is not relied upon
                self.execution = CosimExecution.from_ssp_file(str(path), step_size=int(round(step * 1e9)))
        except AssertionError:
            raise CosimError(f"libcosim could not load {path}: {get_last_error_message()}") from None
        self.observer = CosimObserver.create_last_value()
        self.execution.add_observer(observer=self.observer)
        self.index = {s.name.decode(): s.index for s in self.execution.slave_infos()}
        self.refs = {name: {v.name.decode(): v.reference for v in self.execution.slave_variables(i)}
                     for name, i in self.index.items()}

    def step(self) -> None:
        if not self.execution.step():
            raise CosimError(f"libcosim: the step from t = {self.execution.status().current_time * 1e-9!r} s failed")

    def reader(self, instance: str, names):
        """A function returning the current values of ``names`` of ``instance`` as a list."""
        missing = [n for n in names if n not in self.refs.get(instance, {})]
        if missing:
            raise CosimError(f"libcosim: instance {instance!r} has no variable {missing[0]!r}")
        index, refs = self.index[instance], [self.refs[instance][n] for n in names]
        return lambda: self.observer.last_real_values(index, refs)

    def close(self) -> None:
        if getattr(self, "execution", None) is not None:
            try:
                self.execution.stop()
            except Exception:
                pass
            self.execution = None


class EcosSystem:
    """The exported ``.ssp`` in Ecos, through ecospy (values named ``instance::variable``).

    Ecos applies an SSP parameter set only when it is named at ``init``, by default
    :data:`cosim.loop.system_export.PARAMETER_SET`; ``parameter_set=None`` names none (the FMUs'
    own start values, which ``cosim export`` makes the scenario's). It shows an input after the
    outputs were moved (``inputs_ahead = True``): the value held over the next step.
    """

    inputs_ahead = True

    def __init__(self, path: str | Path, scenario, parameter_set: str | None = PARAMETER_SET):
        try:
            from ecospy import EcosSimulation
            from ecospy.lib import EcosLib
        except ImportError:
            raise CosimError("Ecos needs ecospy: pip install ecospy (and Debian's libtbb12)") from None
        EcosLib.set_log_level("warn")
        try:
            self.sim = EcosSimulation(ssp_path=str(path), step_size=scenario.simulation.step)
            self.sim.init(start_time=scenario.simulation.start, parameter_set=parameter_set)
        except Exception as e:  # ecospy raises a bare Exception holding Ecos's last error
            raise CosimError(f"Ecos could not load {path}: {e}") from None

    def step(self) -> None:
        self.sim.step(1)

    def reader(self, instance: str, names):
        ids = [f"{instance}::{n}" for n in names]
        get = self.sim.get_real
        return lambda: [get(i) for i in ids]

    def close(self) -> None:
        if getattr(self, "sim", None) is not None:
            self.sim.terminate()
            self.sim.free()
            self.sim = None


def ecos_cli(ssp: str | Path, folder: str | Path, scenario, logged: dict, bare: bool = True,
             parameter_set: str | None = PARAMETER_SET):
    """Run ``ecos simulate`` (Ecos's C++ command line, ecospy's binary) on ``ssp`` in ``folder``.

    ``logged`` is ``{instance: [variable, ...]}``, what its CSV holds (6 decimals). With
    ``bare`` the program gets nothing but ``PATH=/usr/bin:/bin`` (and its own library
    folder): no Python. Returns ``(completed process, {column: array})``, columns
    ``iterations``, ``time`` and ``instance::variable``; row ``i`` is after ``i`` steps.
    ``parameter_set=None`` names no ``--parameterSet``.
    """
    import csv
    import shutil
    import subprocess

    import ecospy

    folder = Path(folder)
    bin_dir = folder / "ecos-bin"
    bin_dir.mkdir(exist_ok=True)
    # a copy made executable: the wheel ships the program without the x bit
    for name in ("ecos", "libecosc.so", "proxyfmu"):
        shutil.copy(Path(ecospy.__file__).parent / "binaries" / name, bin_dir / name)
        (bin_dir / name).chmod(0o755)
    (folder / "CsvConfig.xml").write_text(
        '<ecos:CsvConfig xmlns:ecos="http://github.com/Ecos-platform/libecos/resources/schema/CsvConfig">'
        "<ecos:components>" + "".join(
            f'<ecos:component name="{k}">' + "".join(f'<ecos:variable name="{v}"/>' for v in names)
            + "</ecos:component>" for k, names in logged.items()) + "</ecos:components></ecos:CsvConfig>")
    sim = scenario.simulation
    env = ["env", "-i", "PATH=/usr/bin:/bin", f"LD_LIBRARY_PATH={bin_dir}"] if bare else []
    proc = subprocess.run([*env, str(bin_dir / "ecos"), "simulate", "--path", str(Path(ssp).resolve()),
                           "--startTime", repr(sim.start), "--stopTime", repr(sim.stop), "--stepSize", repr(sim.step),
                           *(["--parameterSet", parameter_set] if parameter_set else []), "--csvConfig", "CsvConfig.xml"],
                          cwd=folder, capture_output=True, text=True, timeout=600)
    columns = {}
    csv_path = folder / f"{Path(ssp).stem}.csv"
    if proc.returncode == 0 and csv_path.is_file():
        with open(csv_path) as f:
            rows = list(csv.reader(f))
        data = np.array([[float(v) for v in row] for row in rows[1:]])
        columns = {name.strip().split("[")[0]: data[:, j] for j, name in enumerate(rows[0])}
    return proc, columns


def record(engine, scenario, progress: bool = False) -> RunResult:
    """Step ``engine`` through ``scenario``; the loop's arrays, read through the engine.

    ``engine`` has ``step()``, ``reader(instance, names) -> callable``, ``close()`` and
    ``inputs_ahead``: whether a read after a step shows the plant's input already moved
    from the controller's output (Ecos), i.e. the value held over the *next* step, rather
    than the one held over the step just taken (libcosim). ``engine`` is closed afterwards.
    A Ctrl-C or SIGTERM raises ``KeyboardInterrupt`` after the step it arrived in, in the
    frame :func:`cosim.loop.master.run_loop` uses too (:func:`cosim.loop.master.polled_loop`).
    """
    n, steps = scenario.n, scenario.steps
    t = time_grid(scenario)
    X = np.empty((steps + 1, 2 * n))
    # U_out: the controller FMU's output u, the actuator's output u_act (the command where no limit is set)
    U, U_out, S, F_ref = (np.empty(steps + 1) for _ in range(4))
    X[0] = list(scenario.initial.y) + list(scenario.initial.v)
    plant = engine.reader(PLANT, [f"y{i + 1}" for i in range(n)] + [f"v{i + 1}" for i in range(n)] + ["u"])
    ctrl = engine.reader(CONTROLLER, ["u", "sigma", "F_ref"])
    # the row of U a read after step k fills: k + 1 where inputs are shown ahead (row 0 read now)
    ahead = int(bool(engine.inputs_ahead))
    if ahead:
        U[0] = plant()[-1]
    with polled_loop(steps, progress, engine.close) as (interrupt, bar):
        begin = time.perf_counter()
        for k in range(steps + 1):
            engine.step()
            *x, u = plant()
            U_out[k], S[k], F_ref[k] = ctrl()
            if k < steps:
                X[k + 1] = x
            if k + ahead <= steps:
                U[k + ahead] = u
            if not math.isfinite(U_out[k]):
                raise CosimError(f"controller output u = {U_out[k]!r} at t = {float(t[k])!r}: the loop diverged")
            if interrupt.signum is not None:
                raise KeyboardInterrupt
            if bar is not None and k % 2000 == 1999:
                bar.update(2000)
        loop_seconds = time.perf_counter() - begin
    if not np.all(np.isfinite(X)):
        raise CosimError("the plant state became non-finite: the loop diverged")
    return RunResult(t=t, x=X, u=U, sigma=S, F_ref=F_ref, loop_seconds=loop_seconds, backend=BACKEND,
                     open_loop=False, controller=_controller_info(scenario, t[:2]),
                     u_cmd=None if scenario.actuator.limits else U_out)


def _controller_info(scenario, t: np.ndarray) -> dict:
    """What metrics.json says of the controller: the in-process controller's own account (``t``: the first times)."""
    from controller import FlatnessController

    return FlatnessController(scenario.controller, scenario.model, scenario.simulation.step,
                              reference_grid(scenario, t)).info()


def run_system(scenario, progress: bool = False, plant_fmu: str | Path | None = None,
               controller_fmu: str | Path | None = None, source: str = "ssp") -> RunResult:
    """Run ``scenario`` as the exported two-FMU system in libcosim; the same :class:`RunResult` as ``run_loop``.

    Parameters
    ----------
    plant_fmu, controller_fmu : path, optional
        The FMUs to wire; missing ones come from the cache (:mod:`cosim.fmu_cache`).
    source : {"ssp", "osp"}
        Load ``CableLoop.ssp`` (``CosimExecution.from_ssp_file``) or ``OspSystemStructure.xml``
        (``from_osp_config_file``).

    A scenario the system cannot express raises :class:`~cosim.errors.ScenarioError`
    (:func:`cosim.loop.system_export.export_problems`) before anything is built.
    """
    problems = export_problems(scenario)
    if problems:
        raise ScenarioError([f"backend {BACKEND}: {p}" for p in problems])
    from .. import fmu_cache

    plant_fmu = plant_fmu or fmu_cache.ensure_fmu(scenario.n, allow_light=True)
    controller_fmu = controller_fmu or fmu_cache.ensure_controller_fmu(scenario.n, allow_light=True)
    with tempfile.TemporaryDirectory(prefix="cable-system-") as tmp:
        # without the zero source of d1..dN: nothing but libcosim reads this system, and a third FMU
        # stepped in Python would cost about a quarter more per step
        paths = export_system(scenario, tmp, plant_fmu, controller_fmu, disturbance_fmu=False)
        engine = LibcosimSystem(paths[source], scenario.simulation.step)
        return record(engine, scenario, progress=progress)
