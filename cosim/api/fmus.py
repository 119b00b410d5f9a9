"""The plant FMU from a script or a notebook: :func:`build_fmu` builds it, :func:`validate` checks any FMU.

Each does what its command does (``cosim build``, ``cosim validate``), through the same
code (:mod:`plant_fmu.build`, :mod:`cosim.compliance`), and checks its options by the
same rules (:mod:`cosim.api.arguments`).
"""
from __future__ import annotations

from pathlib import Path

from .arguments import FMI_VERSION, JOBS, MASSES, PATH, SWITCH, TIMEOUT, checked, optional
from ..errors import ScenarioError


def build_fmu(masses: int = 3, out=None, *, light: bool = False, cross_check: bool = True,
              fmi_version: int = 2) -> Path:
    """Build the plant FMU (``CableFmu.fmu``) for ``masses`` masses, as ``cosim build`` does.

    Parameters
    ----------
    masses : int
        The number of lumped masses N (``--masses``), 1 to :data:`cosim.scenario.schema.MAX_MASSES`.
    out : str or os.PathLike, optional
        The folder to build into, with the FMI cross-check files beside the FMU
        (``--out``). ``None``: the cached FMU ``cosim run`` uses, built if missing or stale.
    light : bool
        Leave the Python runtime out (``--light``); needs ``out``.
    cross_check : bool
        Write the FMI cross-check files beside the FMU (with ``out``).
    fmi_version : int
        2 (``CableFmu.fmu``) or 3 (``--fmi 3``: ``CableFmu3.fmu``, the same plant as an FMI 3.0
        co-simulation FMU; self-contained only, so not with ``light``).

    Returns
    -------
    pathlib.Path
        The FMU's absolute path.

    Raises
    ------
    ScenarioError
        A bad ``masses`` or ``fmi_version``, ``light`` without ``out`` or with ``fmi_version=3``, or an
        ``out`` that cannot be written.
    CosimError
        Without ``light``, the FMU cannot carry its Python runtime (the one line names why and
        ``--light``): no light FMU is returned instead.
    """
    from ..output.files import folder_problem

    masses, light, cross_check, _, fmi_version = checked(
        ("masses", masses, MASSES), ("light", light, SWITCH), ("cross_check", cross_check, SWITCH),
        ("out", out, optional(PATH)), ("fmi_version", fmi_version, FMI_VERSION))
    if fmi_version == 3 and light:
        raise ScenarioError("light=True is for FMI 2.0 only: the FMI 3.0 FMU is self-contained")
    if out is None:
        if light:
            raise ScenarioError("light=True needs out: the cache holds the self-contained FMU only")
        from ..fmu_cache import ensure_fmu, ensure_fmu3

        def make():
            return ensure_fmu3(masses) if fmi_version == 3 else ensure_fmu(masses)
    else:
        problem = folder_problem(out)
        if problem is not None:
            raise ScenarioError(f"out {out}: {problem}")
        from plant_fmu.build import build_fmu as build
        from plant_fmu.fmi3_build import build_fmu3

        from ..fmu_cache import checked_build

        def make():
            if fmi_version == 3:
                return checked_build(build_fmu3, out, masses, cross_check=cross_check)
            return checked_build(build, out, masses, cross_check=cross_check, light=light)
    from ..interrupt import INTERRUPT

    with INTERRUPT.guarded():  # SIGTERM too removes the build's temporary files
        return make().resolve()


class Report:
    """The verdict of :func:`validate` on one FMU.

    Parameters
    ----------
    report : cosim.compliance.Report
        What the compliance suite found.

    Attributes
    ----------
    ok : bool
        The FMU is compliant: no check found a problem.
    problems : list of str
        Every problem, one line each: ``check: location: message``.
    fmu : str
        The FMU checked.
    """

    def __init__(self, report):
        self._report = report
        self.fmu = report.fmu
        self.ok = report.compliant
        self.problems = [p.line() for p in report.problems]

    def to_dict(self) -> dict:
        """The report as plain data: what ``cosim validate --report FILE.json`` writes.

        Returns
        -------
        dict
            ``fmu``, ``compliant``, ``summary`` (counts), ``checks`` (name, status, note,
            seconds, problems) and ``problems``.
        """
        from ..compliance.report import to_dict

        return to_dict(self._report)

    def __str__(self) -> str:
        from ..compliance import to_text

        return to_text(self._report)

    def __repr__(self) -> str:
        return f"<cosim.Report: {self._report.summary()}>"


def validate(fmu, *, input_csv=None, reference_csv=None, timeout: float = 60.0, jobs: int | None = None) -> Report:
    """Check an FMI 2.0 or 3.0 co-simulation FMU, ours or any other, as ``cosim validate`` does.

    Parameters
    ----------
    fmu : str or os.PathLike
        The FMU file.
    input_csv, reference_csv : str or os.PathLike, optional
        The cross-check input and reference (default: ``<model>_in.csv`` and
        ``<model>_ref.csv`` beside the FMU).
    timeout : float
        Seconds each dynamic check may take before it counts as a hang.
    jobs : int, optional
        Dynamic checks run at once (default: the CPU count, at least 2).

    Returns
    -------
    Report
        ``ok``, ``problems`` and ``to_dict()``; ``str(report)`` is the command's text report.

    Raises
    ------
    ScenarioError
        What cannot be checked at all (a missing file, not a zip, not FMI 2.0 or 3.0
        co-simulation) or a bad option: the command's exit status 2.
    """
    from ..compliance import UsageError
    from ..compliance import validate as check

    fmu, input_csv, reference_csv, timeout, jobs = checked(
        ("fmu", fmu, PATH), ("input_csv", input_csv, optional(PATH)), ("reference_csv", reference_csv, optional(PATH)),
        ("timeout", timeout, TIMEOUT), ("jobs", jobs, JOBS))
    try:
        return Report(check(fmu, input_csv=input_csv, reference_csv=reference_csv, timeout=timeout, jobs=jobs))
    except UsageError as e:
        raise ScenarioError(str(e)) from None
