"""Run the whole suite on one FMU: static checks here, each dynamic check in a child process.

A child that dies on a signal, exits without a result or does not finish within the
timeout is a problem of that check, located at the FMI call it was making (from its
trace file). Children run a few at a time; the report lists checks in a fixed order.
"""
from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
import zipfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from controller.checks import shown

from .archive import ArchiveError, extract, read_model_description
from .dynamic import CHECKS
from .model import ModelError, read_model_info
from .report import CheckResult, Problem, Report
from .static import binary_refusal, check_binary, platform_binary, static_checks

DEFAULT_TIMEOUT = 60.0
PACKAGE_ROOT = Path(__file__).resolve().parents[2]  # the folder holding cosim/


class UsageError(ValueError):
    """Not something this suite can check (missing file, not a zip, not FMI 2.0 or 3.0 co-simulation)."""


def _cross_check_table(path: Path, option: str | None):
    """The cross-check CSV at ``path`` read by fmpy's rule, after it is checked to be a bounded, regular,
    UTF-8 file; else why not: a :class:`UsageError` for a file the user named (``option``), the text of
    a problem for one found beside the FMU."""
    from fmpy.util import read_csv

    from ..textfile import read_bytes

    def refuse(why: str):
        if option is not None:
            raise UsageError(f"{option} {path}: {why}")
        return why

    try:
        text = read_bytes(path).decode("utf-8")
    except OSError as e:
        return refuse(f"cannot be read ({e.strerror or e})")
    except UnicodeDecodeError as e:
        return refuse(f"not UTF-8 text (byte 0x{e.object[e.start]:02x} at offset {e.start}); "
                      f"expected an FMI cross-check CSV")
    try:
        table = read_csv(str(path)) if "\x00" not in text else None
        columns = len(table.dtype.names or ()) if table is not None else 0
    except Exception as e:  # fmpy raises what float(), numpy or indexing raise
        table, columns, why = None, 0, f" ({type(e).__name__}: {shown(str(e))})"
    else:
        why = ""
    if table is None or columns < (2 if option != "--input" else 1) or table.size < 1:
        return refuse(f"not an FMI cross-check CSV{why}: expected a header row of names (time first), then rows "
                      f"of numbers")
    return None


def _cross_check_options(fmu: Path, info, input_csv, reference_csv, max_steps: int) -> dict:
    """The cross-check's files and time grid (``cross_check``), why it is skipped (``cross_check_note``)
    or what is wrong with the files beside the FMU (``cross_check_problem``). A file the user named
    that cannot serve is a :class:`UsageError`, as is ``input_csv`` with no reference to compare with."""
    from fmpy.util import read_ref_opt_file

    stem = fmu.stem
    ref = Path(reference_csv) if reference_csv else fmu.with_name(f"{stem}_ref.csv")
    inp = Path(input_csv) if input_csv else fmu.with_name(f"{stem}_in.csv")
    if not ref.is_file() and reference_csv is None:
        if input_csv is not None:
            raise UsageError(f"--input {input_csv}: there is no reference to compare the run with (no {ref.name} "
                             f"beside the FMU); give --reference too")
        return {"cross_check_note": f"no {ref.name} beside the FMU; give --reference"}
    for path, option in ((ref, "--reference" if reference_csv else None),
                         (inp if inp.is_file() or input_csv else None, "--input" if input_csv else None)):
        why = None if path is None else _cross_check_table(path, option)
        if why is not None:
            return {"cross_check_problem": (path.name, why)}
    opt_file = ref.with_name(ref.name[:-len("_ref.csv")] + "_ref.opt") if ref.name.endswith("_ref.csv") else None
    de = info.default_experiment or {}
    start, stop, step = de.get("startTime") or 0.0, de.get("stopTime"), de.get("stepSize")
    if opt_file is not None and opt_file.is_file():
        try:
            opt = read_ref_opt_file(str(opt_file))
        except Exception as e:  # fmpy raises a bare Exception on a bad .opt file, or what float() raises
            return {"cross_check_problem": (opt_file.name, shown(str(e)))}
        start, stop, step = opt["StartTime"], opt["StopTime"], opt["StepSize"]
    source = opt_file.name if opt_file is not None and opt_file.is_file() else ref.name
    if stop is None or not step or step <= 0:
        return {"cross_check_problem": (source, "no StopTime and StepSize > 0 (neither a _ref.opt file nor the "
                                                "DefaultExperiment gives them)")}
    steps = (stop - start) / step if all(map(math.isfinite, (start, stop, step))) else math.inf
    if not (0 < steps <= max_steps):
        return {"cross_check_problem": (source, f"StartTime = {start!r}, StopTime = {stop!r} and StepSize = "
                                                f"{step!r} give {steps:.6g} steps; expected StartTime < StopTime, "
                                                f"all finite, and at most {max_steps:,} steps")}
    return {"cross_check": {"reference": str(ref.resolve()), "input": str(inp.resolve()) if inp.is_file() else None,
                            "start": start, "stop": stop, "step": step}}


def _last_call(trace: Path) -> str:
    try:
        lines = trace.read_text(errors="replace").splitlines()
    except OSError:
        lines = []
    return lines[-1] if lines else "before its first FMI call"


def _run_child(check: str, work: Path, timeout: float) -> CheckResult:
    """One check in a child process; a crash, a hang, a lost result or a process left running are problems.

    The child's output goes to files, not pipes, so that a process the FMU started, which
    inherits them, cannot hold the check up; when the child has exited, whatever is left
    of its process group (start_new_session) is killed and reported.
    """
    result_file, trace, log = work / f"{check}.result.json", work / f"{check}.trace", work / f"{check}.stderr"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [str(PACKAGE_ROOT), os.environ.get("PYTHONPATH")])))
    cmd = [sys.executable, "-m", "cosim.compliance.child", check, str(work / "config.json"), str(result_file), str(trace)]
    began = time.monotonic()
    with open(log, "wb") as err:
        proc = subprocess.Popen(cmd, cwd=work, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                stderr=err, start_new_session=True)
    r = CheckResult(check)
    try:
        proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        _kill_group(proc.pid)
        proc.wait()
        r.problems.append(Problem(check, f"during {_last_call(trace)}",
                                  f"no answer after {timeout:g} s: the FMU hangs (the process was killed)"))
        r.seconds = time.monotonic() - began
        return r
    r.seconds = time.monotonic() - began
    if _kill_group(proc.pid):
        r.problems.append(Problem(check, f"after {_last_call(trace)}", "the check's process exited, but a child "
                                  "process the FMU started was still running and kept the check's output open "
                                  "(it was killed): an FMU must not leave processes behind"))
    if proc.returncode < 0:
        try:
            name = signal.Signals(-proc.returncode).name
        except ValueError:
            name = f"signal {-proc.returncode}"
        r.problems.append(Problem(check, f"during {_last_call(trace)}", f"the FMU crashed the process ({name})"))
        return r
    try:
        data = json.loads(result_file.read_text())
    except (OSError, ValueError):  # none, or damaged by the FMU's code (it ran in that folder)
        r.problems.append(Problem(check, f"during {_last_call(trace)}", f"the process exited with status "
                                  f"{proc.returncode} without a result: {_tail(log)}"))
        return r
    r.skipped, r.note = data.get("skipped", False), data.get("note", "")
    r.problems += [Problem(check, p["location"], p["message"]) for p in data.get("problems", [])]
    r.exports = data.get("exports")
    return r


def _kill_group(pgid: int) -> bool:
    """Kill every process left in the process group ``pgid``; whether there was any."""
    try:
        os.killpg(pgid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        return False
    return True


def _tail(log: Path) -> str:
    """The last line the child wrote to stderr (read from its end: an FMU may write a lot)."""
    try:
        with open(log, "rb") as f:
            f.seek(max(0, os.fstat(f.fileno()).st_size - 4096))
            text = f.read().decode(errors="replace")
    except OSError:
        text = ""
    line = (text.strip().splitlines() or ["no output"])[-1]
    return line if len(line) <= 200 else line[:200] + "..."


def _is_zip(fmu: Path) -> bool:
    """Whether ``fmu`` ends with a zip end record; one that zipfile refuses to read (a zip64 locator
    spanning disks) is a zip, whose damage ``fmu.archive`` reports."""
    try:
        return zipfile.is_zipfile(fmu)
    except zipfile.BadZipFile:
        return True


def validate(fmu, input_csv=None, reference_csv=None, timeout: float = DEFAULT_TIMEOUT, jobs: int | None = None,
             max_steps: int = 100_000, only=None) -> Report:
    """Check the FMI 2.0 (or, by :func:`cosim.compliance.fmi3.validate3`, 3.0) co-simulation FMU ``fmu``.

    ``input_csv``/``reference_csv`` default to ``<stem>_in.csv``/``<stem>_ref.csv`` beside
    the FMU; ``timeout`` is per dynamic check [s]; ``only`` names the dynamic checks to run
    (``None``: all of them; empty: none). Raises :class:`UsageError` for what cannot be checked at all.
    """
    fmu = Path(fmu)
    if not fmu.is_file():  # a FIFO or a device is never opened (it could block, or never end)
        raise UsageError(f"{fmu}: not a regular file" if fmu.exists() else f"{fmu}: no such file")
    if not _is_zip(fmu):
        raise UsageError(f"{fmu} is not an FMU (not a zip archive)")
    for given in (input_csv, reference_csv):
        if given is not None and not os.path.lexists(given):  # what else it is: _cross_check_table
            raise UsageError(f"{given}: no such file")
    unknown = sorted(set(only or ()) - set(CHECKS))
    if unknown:
        raise UsageError(f"unknown check {', '.join(unknown)}; the dynamic checks are {', '.join(CHECKS)}")
    report = Report(str(fmu))
    try:
        xml = read_model_description(fmu)
    except ArchiveError as e:
        report.results.append(CheckResult(e.problem.check, [e.problem]))
        return report
    try:
        info = read_model_info(xml)
    except ModelError as e:
        report.results.append(CheckResult("xml.fmpy", [Problem("xml.fmpy", "modelDescription.xml", str(e))]))
        return report
    if info.fmi_version.startswith("3."):
        from .fmi3 import validate3

        return validate3(fmu, xml, input_csv, reference_csv, timeout, jobs, max_steps, only)
    if info.fmi_version != "2.0":
        raise UsageError(f"{fmu} is an FMI {info.fmi_version or '(no fmiVersion)'} FMU; "
                         f"cosim validate checks FMI 2.0 and 3.0 co-simulation FMUs")
    if info.model_identifier is None:
        raise UsageError(f"{fmu} has no <CoSimulation> element (model exchange only); "
                         f"cosim validate checks FMI 2.0 co-simulation FMUs")

    cross_check = _cross_check_options(fmu, info, input_csv, reference_csv, max_steps)
    with tempfile.TemporaryDirectory(prefix="cosim_validate_") as tmp:
        work = Path(tmp)
        root = work / "fmu"
        try:
            report.results.append(CheckResult("fmu.archive", extract(fmu, root)))
        except ArchiveError as e:  # the file changed since its modelDescription was read
            report.results.append(CheckResult(e.problem.check, [e.problem]))
            return report
        report.results += static_checks(fmu, root, info)

        options = {"max_steps": max_steps, **cross_check}
        (work / "config.json").write_text(json.dumps({"root": str(root), "info": info.to_dict(), "options": options}))
        # no binary is loaded from outside the extracted FMU: checked here, and again in the child
        refusal = binary_refusal(root, info)
        binary = next(r for r in report.results if r.name == "binary.exports")
        if refusal is None and any("cannot read its exported symbols" in p.message for p in binary.problems):
            exports = _run_child("binary.exports", work, timeout)
            if getattr(exports, "exports", None) is not None:
                report.results[report.results.index(binary)] = check_binary(root, info, set(exports.exports))
        names = [n for n in CHECKS if only is None or n in only]
        if refusal is not None or not platform_binary(root, info).is_file():
            note = f"{refusal}: no binary is loaded" if refusal else "no binary for this platform"
            report.results += [CheckResult(n, skipped=True, note=note) for n in names]
            return report
        jobs = jobs or max(2, os.cpu_count() or 1)
        with ThreadPoolExecutor(max_workers=jobs) as pool:
            dynamic = list(pool.map(lambda n: _run_child(n, work, timeout), names))
        problem = options.get("cross_check_problem")
        for r in dynamic:
            if r.name == "run.cross-check" and problem:
                r.skipped, r.note = False, ""
                r.problems = [Problem(r.name, problem[0], problem[1])]
        report.results += dynamic
    return report
