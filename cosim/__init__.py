"""cable-cosim: the flexible cable's flatness-based sliding-mode loop, with the plant as an FMI 2.0 FMU.

The Python API (:mod:`cosim.api`), in the style of python-control and fmpy::

    import cosim

    run = cosim.run()                  # the paper's closed loop (section 4), Figs. 2-5
    run.plot("fig4b")                  # a matplotlib figure; run.t, run.y, run.u, run.e, run.metrics

- :func:`run` runs one scenario and returns a :class:`Run` (arrays, metrics, figures);
- :func:`sweep` runs a robustness study and returns its ``summary.csv`` as a pandas table;
- :func:`build_fmu` builds the plant FMU; :func:`validate` checks any FMI 2.0 CS FMU and
  returns a :class:`Report`.

Bad input raises :class:`ScenarioError` (the CLI's exit status 2), a failed run
:class:`CosimError` (exit status 1), each with the ``cosim`` command's one-line message.
The names are imported on first use: ``import cosim`` loads neither fmpy nor matplotlib.
"""
from .errors import CosimError, ScenarioError

__all__ = ["run", "Run", "sweep", "build_fmu", "validate", "Report", "CosimError", "ScenarioError"]
# the names cosim.api re-exports (from cosim.api.runs, sweeps, fmus), imported on first use
_API = ("run", "Run", "sweep", "build_fmu", "validate", "Report")


def __getattr__(name):
    if name in _API:
        from . import api

        # kept in the module's namespace: found there from now on (and by pdoc)
        value = globals()[name] = getattr(api, name)
        return value
    if name == "__version__":
        from fmu_kit.build import package_version

        return package_version()
    raise AttributeError(f"module 'cosim' has no attribute {name!r}")


def __dir__():
    return sorted({*globals(), *__all__})
