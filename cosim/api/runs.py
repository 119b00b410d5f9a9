"""One run from a script or a notebook: :func:`run` and the :class:`Run` it returns.

:func:`run` does what ``cosim run`` does, through the same code (:mod:`cosim.loop.runner`):
:func:`plan_run` resolves and checks everything (the CLI's seam, so that it can say what
an interrupted run left), :meth:`RunPlan.execute` runs it and writes ``out``.
"""
from __future__ import annotations

import json
from pathlib import Path

from controller.checks import Rule

from .arguments import (FMI_VERSION, SWITCH, checked, given_tables, memory_budget, out_folder, overrides, pandas_module,
                        require)
from ..errors import ScenarioError

# the aliases of Run.plot's kinds: Figs. 3 and 4a are one figure
_KIND_ALIASES = {"fig3": "fig3_4a", "fig4a": "fig3_4a"}


class Run:
    """One run: its arrays, the metrics of ``metrics.json``, the resolved scenario, its figures.

    Made by :func:`run`; row ``n`` of every array is the communication point ``t_n``, and
    ``u[n]`` is the input the plant held over ``[t_n, t_n+1)`` (as in ``results.csv``).

    Parameters
    ----------
    result : cosim.loop.master.RunResult
        The arrays of the run.
    scenario : cosim.scenario.load.Scenario
        The resolved scenario it ran.
    metrics : dict
        The metrics as ``metrics.json`` holds them (:func:`cosim.loop.runner.simulate`).
    companion : cosim.loop.master.RunResult, optional
        The open-loop companion of a closed-loop run (Fig. 2).
    folder : pathlib.Path, optional
        The run folder it was written to.

    Attributes
    ----------
    t : numpy.ndarray
        Time ``t_n = start + n h`` [s], shape ``(steps + 1,)``.
    y, v : numpy.ndarray
        Positions y1..yN [m] and velocities v1..vN [m/s], shape ``(steps + 1, N)``.
    u : numpy.ndarray
        The input held over ``[t_n, t_n+1)`` [N] (after the actuator and the input delay).
    u_cmd : numpy.ndarray or None
        The controller's command [N]; ``None`` in open loop.
    sigma : numpy.ndarray
        The sliding surface (24); NaN in open loop.
    F_ref : numpy.ndarray
        The reference F* [m].
    e : numpy.ndarray
        The tracking error of Fig. 4b, ``e_F = F* - F`` [m].
    metrics : dict
        What ``metrics.json`` holds (``loop_seconds`` and ``us_per_step`` are timings).
    scenario : cosim.scenario.load.Scenario
        The resolved, typed scenario.
    open_loop : bool
        Whether the run is open loop (Fig. 2).
    folder : pathlib.Path or None
        Where the run was written (``out`` of :func:`run`, or :meth:`save`), else ``None``.
    """

    def __init__(self, result, scenario, metrics: dict, companion=None, folder=None):
        self._result, self._companion = result, companion
        self.scenario = scenario
        # the dict of metrics.json: what json makes of it (tuples as lists)
        self.metrics = json.loads(json.dumps(metrics))
        self.folder = None if folder is None else Path(folder)
        self.open_loop = bool(result.open_loop)

    t = property(lambda self: self._result.t, doc="Time t_n [s].")
    y = property(lambda self: self._result.y, doc="Positions y1..yN [m], one column per mass.")
    v = property(lambda self: self._result.x[:, self._result.n:], doc="Velocities v1..vN [m/s].")
    u = property(lambda self: self._result.u, doc="The input held over [t_n, t_n+1) [N].")
    u_cmd = property(lambda self: self._result.u_cmd, doc="The controller's command [N]; None in open loop.")
    sigma = property(lambda self: self._result.sigma, doc="The sliding surface (24); NaN in open loop.")
    F_ref = property(lambda self: self._result.F_ref, doc="The reference F* [m].")
    e = property(lambda self: self._result.error, doc="The tracking error e_F = F* - F [m] (Fig. 4b).")

    def __repr__(self) -> str:
        m = self.metrics
        what = "open loop" if self.open_loop else f"closed loop, law {m.get('controller', {}).get('law')}"
        err = m.get("max_abs_error_after_transient")
        tail = "" if err is None else f", max |e| after 2 s {err:.3e} m"
        return f"<cosim.Run: {what}, {m['steps']} steps of {m['h']:g} s ({m['backend']}){tail}>"

    def to_pandas(self):
        """The arrays as a table with the columns of ``results.csv``.

        Returns
        -------
        pandas.DataFrame
            Columns ``time, y1..yN, v1..vN, F_ref, u, [u_cmd,] sigma, e``, one row per ``t_n``.

        Raises
        ------
        ModuleNotFoundError
            Without pandas (install the optional extra ``pandas``).
        """
        from ..output.run_folder import csv_columns

        return pandas_module("Run.to_pandas()").DataFrame(csv_columns(self._result))

    def plot(self, kind: str | None = None):
        """The paper's figures of this run, as matplotlib figures (nothing is shown or saved).

        Parameters
        ----------
        kind : str, optional
            ``"fig2"`` (open loop: the run itself or its companion), ``"fig3_4a"`` (F and F*;
            also ``"fig3"``, ``"fig4a"``), ``"fig4b"`` (the error), ``"fig5a"`` (the input) or
            ``"fig5b"`` (the sliding surface). ``None`` or ``"all"``: every figure the run has.

        Returns
        -------
        matplotlib.figure.Figure or dict of str to matplotlib.figure.Figure
            The figure of ``kind``; for ``None``, ``{kind: figure}`` in the paper's order.

        Raises
        ------
        ScenarioError
            A kind this run does not have (``fig2`` of a closed-loop run without its companion).
        """
        from ..output.figures import run_figures

        k = self.scenario.plant.k
        if kind is None or kind == "all":
            return run_figures(self._result, self._companion, k=k)
        kinds = self._kinds()
        rule = Rule(f"one of {', '.join(kinds)} for this run (fig2 needs an open-loop run or the open-loop "
                    "companion)", lambda v: isinstance(v, str) and _KIND_ALIASES.get(v, v) in kinds)
        require([("kind", kind, rule)])
        name = _KIND_ALIASES.get(kind, kind)
        return run_figures(self._result, self._companion, k=k, kinds=(name,))[name]

    def _kinds(self) -> list:
        from ..output.figures import figure_kinds

        return list(figure_kinds(self.open_loop, self.open_loop or self._companion is not None))

    def save(self, folder, *, force: bool = False, figures: bool = True) -> Path:
        """Write the run folder ``cosim run --out folder`` writes, published whole.

        Parameters
        ----------
        folder : str or os.PathLike
            The run folder: new, or empty (or, with ``force``, holding an earlier run only);
            ``""`` is a new folder under ``./runs/``.
        force : bool
            Replace an earlier run there (``cosim run --force``).
        figures : bool
            Write the PNG figures (``False``: ``cosim run --no-figures``).

        Returns
        -------
        pathlib.Path
            The folder written: ``folder``, or its real path where ``folder`` does not lead there.

        Raises
        ------
        ScenarioError
            ``folder`` cannot take a run (not writable, not empty, ...): nothing is written.
        """
        from ..interrupt import INTERRUPT
        from ..output.run_folder import RunWriter, default_out_dir
        from ..loop.runner import write_run

        force, figures = checked(("force", force, SWITCH), ("figures", figures, SWITCH))
        writer = RunWriter(out_folder(folder, "folder", default=default_out_dir), force=force)
        with INTERRUPT.guarded():  # SIGTERM too leaves no staging folder
            write_run(writer, self.scenario, self._result, self._companion, self.metrics, figures=figures)
        self.folder = writer.out
        return self.folder


class RunPlan:
    """A checked run with nothing simulated yet: :func:`run` in two steps, the seam ``cosim run`` uses.

    ``writer`` (a :class:`~cosim.output.run_folder.RunWriter`, or ``None``) is made when ``out`` is
    checked, so the CLI can say what an interrupted run left there.
    """

    def __init__(self, scenario, companion, writer, figures: bool, fmi_version: int = 2):
        self.scenario, self.companion, self.writer, self.figures = scenario, companion, writer, figures
        self.fmi_version = fmi_version  # the plant FMU's FMI version (3: CableFmu3.fmu, fmpy backend only)

    def execute(self, progress: bool = False) -> Run:
        """Run it (building the FMU its backend needs, or finding it in the cache) and write ``out``."""
        from ..loop.backends import needs_fmu
        from ..interrupt import INTERRUPT
        from ..loop.runner import simulate, write_run

        progress = checked(("progress", progress, SWITCH))
        # Ctrl-C and SIGTERM stop the loop and leave no staging folder (cosim.interrupt)
        with INTERRUPT.guarded():
            fmu = None
            if needs_fmu(self.scenario.simulation.backend):  # built once, or found in the cache
                from ..fmu_cache import ensure_fmu, ensure_fmu3

                fmu = ensure_fmu3(self.scenario.n) if self.fmi_version == 3 else ensure_fmu(self.scenario.n,
                                                                                           allow_light=True)
            result, extra, m = simulate(self.scenario, self.companion, progress=progress, fmu_path=fmu)
            if self.fmi_version == 3:
                m["fmi_version"] = "3.0"
            if self.writer is not None:
                write_run(self.writer, self.scenario, result, extra, m, figures=self.figures)
        return Run(result, self.scenario, m, companion=extra, folder=None if self.writer is None else self.writer.out)


def plan_run(scenario=None, *, set=None, step=None, stop=None, backend=None, open_loop=False, out=None,
             force=False, figures=True, companion=True, max_memory=None, fmi_version=2) -> RunPlan:
    """Resolve and check everything :func:`run` needs, in the CLI's order; nothing runs or is written.

    ``fmi_version`` 3 (``cosim run --fmi 3``) steps the FMI 3.0 plant FMU, which only the fmpy backend runs.
    """
    from ..scenario.budget import check_run
    from ..output.run_folder import default_out_dir
    from ..loop.runner import scenario_toml
    from ..scenario.load import load_scenario

    open_loop, force, figures, companion, fmi_version = checked(
        ("open_loop", open_loop, SWITCH), ("force", force, SWITCH), ("figures", figures, SWITCH),
        ("companion", companion, SWITCH), ("fmi_version", fmi_version, FMI_VERSION))
    path, tables, source = given_tables(scenario, "run")
    values = overrides(set)
    # open_loop=False is "not given", like a missing --open-loop: the scenario's own setting stands
    resolved = load_scenario(path, values, tables=tables, source=source, step=step, stop=stop,
                             backend=backend, open_loop=True if open_loop else None)
    extra = None
    if companion and not resolved.simulation.open_loop:
        extra = load_scenario(path, values, tables=tables, source=source, step=step, stop=stop,
                              backend=backend, open_loop=True)
    # what the run will allocate, against the memory budget, before anything is allocated
    check_run(resolved, extra, figures=figures and out is not None, budget=memory_budget(max_memory))
    if fmi_version == 3 and resolved.simulation.backend != "fmpy":
        raise ScenarioError(f"--fmi 3 runs the FMI 3.0 FMU with the fmpy backend only, not "
                            f"simulation.backend = {resolved.simulation.backend!r}")
    writer = None
    if out is not None:
        from ..output.run_folder import RunWriter

        # out and what will be written there are checked before anything runs; "" is a new folder under ./runs/
        writer = RunWriter(out_folder(out, default=default_out_dir), force=force)
        scenario_toml(resolved)
    return RunPlan(resolved, extra, writer, figures, fmi_version)


def run(scenario=None, *, set=None, step=None, stop=None, backend=None, open_loop=False, out=None,
        progress=False, force=False, figures=True, companion=True, max_memory=None, fmi_version=2) -> Run:
    """Run one closed loop (or open loop), as ``cosim run`` does, and return it.

    With no argument this is the paper's closed loop (section 4) on the fmpy backend, with
    its open-loop companion for Fig. 2. Values come from the paper's defaults, then
    ``scenario``, then ``set``, then the named options.

    Parameters
    ----------
    scenario : str, os.PathLike, dict or cosim.scenario.load.Scenario, optional
        A shipped scenario's name (``"robust"``; ``cosim scenarios`` lists them), a scenario file's
        path (a ``str`` holding a ``/`` or ending in ``.toml``, or any ``os.PathLike``), a TOML
        string, TOML tables as a dict (``{"plant": {"k": 1.2}}``) or a resolved scenario (such as
        ``Run.scenario``). ``None``: the paper's defaults.
    set : dict, optional
        ``{dotted key: value}`` overrides, e.g. ``{"controller.W": 3000.0}`` (``--set``).
    step, stop : float, optional
        The communication step h [s] and the stop time [s] (``--step``, ``--stop``).
    backend : str, optional
        A name of :data:`cosim.loop.backends.REGISTRY`: ``"fmpy"``, ``"libcosim"``, ``"inprocess"``, ...
    open_loop : bool
        ``True`` runs Fig. 2's open loop (``--open-loop``); ``False`` keeps the scenario's
        ``simulation.open_loop``.
    out : str or os.PathLike, optional
        Write the run folder ``cosim run --out`` writes (results.csv, metrics.json,
        scenario.toml, the figures), published whole; ``""`` is a new folder under ``./runs/``,
        as ``cosim run`` makes with no ``--out``. ``None``: nothing is written.
    progress : bool
        Show a progress bar on runs longer than about 2 s.
    force : bool
        Replace an earlier run in ``out`` (``--force``).
    figures : bool
        Write the PNG figures into ``out`` (``False``: ``--no-figures``).
    companion : bool
        Also run the open-loop companion of a closed loop (Fig. 2; ``False``: ``--no-companion``).
    max_memory : int or str, optional
        The memory budget in bytes, or a size such as ``"4G"`` (``--max-memory``; default:
        half the machine's memory).
    fmi_version : int
        The plant FMU the run steps: 2 (``CableFmu.fmu``) or 3 (``--fmi 3``: ``CableFmu3.fmu``, the
        same plant as an FMI 3.0 FMU, fmpy backend only; the same trajectory bit for bit, and
        ``metrics["fmi_version"] == "3.0"``).

    Returns
    -------
    Run
        The arrays, metrics, resolved scenario and figures of the run.

    Raises
    ------
    ScenarioError
        A bad scenario, override or option, or an ``out`` that cannot take the run: every
        problem, one line each, before anything runs.
    CosimError
        The run failed (an FMI error, a diverged loop).
    """
    plan = plan_run(scenario, set=set, step=step, stop=stop, backend=backend, open_loop=open_loop, out=out,
                     force=force, figures=figures, companion=companion, max_memory=max_memory,
                     fmi_version=fmi_version)
    return plan.execute(progress=progress)

