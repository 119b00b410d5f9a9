"""One run end to end: pick the backend, run the loop, write the run folder."""
from __future__ import annotations

from pathlib import Path

import tomli_w

from .backends import make_backend
from .master import RunResult, metrics, run_loop


def run_scenario(scenario, progress: bool = False, fmu_path: str | Path | None = None) -> RunResult:
    """Run ``scenario`` on its backend; a backend that steps the FMU needs ``fmu_path``.

    Nothing is built here: the caller asks for the FMU (:func:`cosim.fmu_cache.ensure_fmu`).
    """
    return run_loop(scenario, make_backend(scenario.simulation.backend, fmu_path), progress=progress)


def execute(scenario, out_dir, figures: bool = True, companion=None, progress: bool = False,
            fmu_path: str | Path | None = None, force: bool = False) -> dict:
    """Run ``scenario`` (and its open-loop ``companion``, for Fig. 2) and write ``out_dir``.

    ``out_dir`` is a folder or a :class:`~cosim.output.RunWriter`; it is checked before
    anything runs (``force``: an earlier run there may be replaced). Returns the metrics.
    Nothing is published unless the runs finish and no interrupt arrived
    (:mod:`cosim.interrupt`); then ``KeyboardInterrupt`` is raised.
    """
    from .output import RunWriter, write_csv

    writer = out_dir if isinstance(out_dir, RunWriter) else RunWriter(out_dir, force=force)
    result = run_scenario(scenario, progress=progress, fmu_path=fmu_path)
    extra = run_scenario(companion, fmu_path=fmu_path) if companion is not None else None
    m = metrics(result)
    m["scenario_source"] = scenario.source
    try:
        writer.open()
        write_csv(writer.path("results.csv"), result)
        writer.write_text("scenario.toml", _toml_header(scenario) + tomli_w.dumps(scenario.to_dict()))
        open_loop = result if result.open_loop else extra
        if extra is not None:
            write_csv(writer.path("results_open_loop.csv"), extra)
            m["open_loop_companion"] = {k: v for k, v in metrics(extra).items()
                                        if k in ("residual_oscillation_after_8s", "peak_abs_u", "steps")}
        if figures:
            from .figures import closed_loop_figures, open_loop_figure

            if open_loop is not None:
                open_loop_figure(open_loop, writer.path("fig2_open_loop.png"), k=scenario.plant.k)
            if not result.open_loop:
                closed_loop_figures(result, writer.stage)
        writer.write_json("metrics.json", m)
        writer.publish()
    except BaseException:
        writer.discard()
        raise
    return m


def _toml_header(scenario) -> str:
    return (f"# Resolved scenario of a cosim run (from {scenario.source}).\n"
            f"# Repeat the run with: cosim run scenario.toml\n\n")
