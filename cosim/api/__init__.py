"""The Python API: runs, sweeps, FMU builds and compliance checks from a script or a notebook.

In the style of python-control's response objects and fmpy's ``simulate_fmu``: one call
runs the paper's loop (or any scenario) and returns its arrays, metrics and figures::

    import cosim

    run = cosim.run(set={"controller.law": "equivalent"}, backend="inprocess")
    run.metrics["max_abs_error_after_transient"], run.plot("fig4b")

Every function does what the matching ``cosim`` command does, through the same code
(:mod:`cosim.loop.runner`, :mod:`cosim.study`, :mod:`cosim.compliance`): a folder given as
``out`` holds exactly what the command writes there, and an error is the command's
one-line message. The names are defined in three modules and re-exported here and
from :mod:`cosim`:

- :mod:`cosim.api.runs`: :func:`run` and :class:`Run`;
- :mod:`cosim.api.sweeps`: :func:`sweep`;
- :mod:`cosim.api.fmus`: :func:`build_fmu`, :func:`validate` and :class:`Report`;

and what they are given (scenarios, overrides, the options' rules) in :mod:`cosim.api.arguments`.

Errors
------
ScenarioError
    Bad input: a scenario key, type or value, an ``out`` folder that cannot be written,
    an FMU that cannot be checked at all. ``problems`` holds every problem found, one line
    each; the CLI prints them and exits with status 2. Nothing has been written.
CosimError
    A run failed: an FMI call returned an error, the loop diverged, sweep workers were
    lost. The CLI prints the line and exits with status 1.
ModuleNotFoundError
    :meth:`Run.to_pandas` and :func:`sweep` without pandas (the optional extra ``pandas``).
"""
from .fmus import Report, build_fmu, validate
from .runs import Run, run
from .sweeps import sweep
from ..errors import CosimError, ScenarioError

__all__ = ["run", "Run", "sweep", "build_fmu", "validate", "Report", "CosimError", "ScenarioError"]
