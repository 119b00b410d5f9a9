"""One run end to end: pick the backend, run the loop, write the run folder."""
from __future__ import annotations

from pathlib import Path

import tomli_w

from .backends import REGISTRY, make_backend
from .master import RunResult, metrics, run_loop


def run_scenario(scenario, progress: bool = False, fmu_path: str | Path | None = None) -> RunResult:
    """Run ``scenario`` on its backend; a backend that steps the FMU needs ``fmu_path``.

    Nothing is built here: the caller asks for the FMU (:func:`cosim.fmu_cache.ensure_fmu`). A
    backend that closes the loop itself (``libcosim-ssp``) runs a closed-loop scenario as the
    exported system (:func:`cosim.loop.system_run.run_system`, which takes the controller FMU from
    the cache); an open-loop one steps the plant FMU alone in that backend's ``make``.
    """
    if REGISTRY[scenario.simulation.backend].closes_loop and not scenario.simulation.open_loop:
        from .system_run import run_system

        return run_system(scenario, progress=progress, plant_fmu=fmu_path)
    return run_loop(scenario, make_backend(scenario.simulation.backend, fmu_path), progress=progress)


def execute(scenario, out_dir, figures: bool = True, companion=None, progress: bool = False,
            fmu_path: str | Path | None = None, force: bool = False) -> dict:
    """Run ``scenario`` (and its open-loop ``companion``, for Fig. 2) and write ``out_dir``.

    ``out_dir`` is a folder or a :class:`~cosim.output.run_folder.RunWriter`; it is checked before
    anything runs (``force``: an earlier run there may be replaced). Returns the metrics.
    Nothing is published unless the runs finish and no interrupt arrived
    (:mod:`cosim.interrupt`); then ``KeyboardInterrupt`` is raised.
    """
    from ..output.run_folder import RunWriter

    writer = out_dir if isinstance(out_dir, RunWriter) else RunWriter(out_dir, force=force)
    result, extra, m = simulate(scenario, companion, progress=progress, fmu_path=fmu_path)
    write_run(writer, scenario, result, extra, m, figures=figures)
    return m


def simulate(scenario, companion=None, progress: bool = False, fmu_path: str | Path | None = None):
    """Run ``scenario`` and its open-loop ``companion`` (if any); nothing is written.

    Returns ``(result, companion_result, metrics)``: the metrics are those of metrics.json.
    """
    from fmu_kit.build import package_version

    from ..fmu_cache import fmu_kind

    result = run_scenario(scenario, progress=progress, fmu_path=fmu_path)
    extra = run_scenario(companion, fmu_path=fmu_path) if companion is not None else None
    m = metrics(result)
    m["scenario_source"] = scenario.source
    m["version"] = package_version()
    m["fmu"] = fmu_kind(fmu_path)
    if extra is not None:
        m["open_loop_companion"] = {k: v for k, v in metrics(extra).items()
                                    if k in ("residual_oscillation_after_8s", "peak_abs_u", "steps")}
    return result, extra, m


def write_run(writer, scenario, result, extra, m: dict, figures: bool = True) -> None:
    """Write one run's folder through ``writer`` (a :class:`~cosim.output.run_folder.RunWriter`) and publish it.

    ``extra`` is the open-loop companion's result or ``None``; ``m`` the metrics of :func:`simulate`.
    On any error, or an interrupt, the staged files are discarded and ``out`` stays as it was.
    """
    from ..output.run_folder import write_csv

    text = scenario_toml(scenario)  # before anything is written: it can refuse
    try:
        writer.open()
        write_csv(writer.path("results.csv"), result)
        writer.write_text("scenario.toml", text)
        if extra is not None:
            write_csv(writer.path("results_open_loop.csv"), extra)
        if figures:
            from ..output.figures import run_figures, save

            save(run_figures(result, extra, k=scenario.plant.k), writer.stage)
        writer.write_json("metrics.json", m)
        writer.publish()
    except BaseException:
        writer.discard()
        raise


def scenario_toml(scenario) -> str:
    """The text of ``scenario.toml``; :class:`~cosim.errors.ScenarioError` if a value is not UTF-8 text.

    A file name that is not UTF-8 (a disturbance's CSV in such a folder) cannot be written to a
    TOML file, which is UTF-8: that is found here, before the run (:func:`cosim.api.runs.plan_run`).
    """
    from ..errors import ScenarioError

    tables = scenario.to_dict()
    text = _toml_header(scenario) + tomli_w.dumps(tables)
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        key, value = next(_not_utf8(tables))
        shown = value.encode("utf-8", "surrogateescape").decode("utf-8", "backslashreplace")
        raise ScenarioError(f"{key} = {shown!r} is not UTF-8 text, and scenario.toml (TOML, UTF-8) must hold "
                            "it; rename the file or its folder") from None
    return text


def _not_utf8(node, key: str = ""):
    """``(dotted key, string)`` of every string in the tables ``node`` that is not UTF-8 text."""
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _not_utf8(v, f"{key}.{k}" if key else k)
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _not_utf8(v, f"{key}[{i}]")
    elif isinstance(node, str):
        try:
            node.encode("utf-8")
        except UnicodeEncodeError:
            yield key, node


def _toml_header(scenario) -> str:
    return (f"# Resolved scenario of a cosim run (from {scenario.source}).\n"
            f"# Repeat the run with: cosim run scenario.toml\n\n")
