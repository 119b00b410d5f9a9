"""``cosim validate FMU``: the FMU compliance suite (``cosim.compliance``) as a subcommand."""
from __future__ import annotations

import argparse
import sys

from .common import fail

VALIDATE_HELP = """\
Check an FMI 2.0 or FMI 3.0 co-simulation FMU, ours or any other, beyond fmpy's validator.

Static: fmpy's validate_fmu, units of every Real, value references unique per type, start
values within [min, max], the DefaultExperiment, the binary for this platform and the fmi2
functions its capability flags require. Dynamic, each in a child process (a crash or a hang
is a problem): the DefaultExperiment run, the cross-check (<model>_in.csv / _ref.csv / _ref.opt
beside the FMU, compared by fmpy's validate_result rule), out-of-order calls, a NaN input, a
non-positive step, FMU state get/set and serialisation, reset, two instances, variable steps.
An FMI 3.0 FMU gets the same checks where they apply, and also: the modelDescription against
the FMI 3.0 schema, array dimensions (a UInt64 structural parameter or constant), the fmi3
exports, fmi3EnterEventMode refused when no Event Mode is declared; its cross-check columns
name array elements as y[1]. A check that does not apply is skipped and says why.

Prints every problem, with where it was found (modelDescription.xml line, or FMI call and
arguments), one line per check, and a summary line last, to stdout. With --report FILE it
also writes the report to FILE: JSON if FILE ends in .json, text otherwise (FILE's folder
must exist and be writable; this is checked before any check runs).
Exit status: 0 compliant, 1 not compliant, 2 bad usage (missing file, not FMI 2.0 or 3.0 CS, an
unwritable --report, an --input or --reference that is not a regular UTF-8 cross-check CSV,
--input with no reference), 130 Ctrl-C, 143 SIGTERM (interrupted: no report file is written).
"""


DEFAULT_TIMEOUT = 60.0  # seconds per dynamic check (cosim.compliance is imported only when the command runs)


def add_parser(sub) -> None:
    p = sub.add_parser("validate", help="check an FMI 2.0 or 3.0 co-simulation FMU for compliance",
                       description=VALIDATE_HELP, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("fmu", help="the FMU file (.fmu)")
    p.add_argument("--report", metavar="FILE", help="also write the report to FILE (JSON if it ends in .json, "
                                                    "else text)")
    p.add_argument("--input", metavar="CSV", help="cross-check input (default: <model>_in.csv beside the FMU)")
    p.add_argument("--reference", metavar="CSV",
                   help="cross-check reference (default: <model>_ref.csv beside the FMU; its _ref.opt beside it)")
    p.add_argument("--timeout", type=float, default=DEFAULT_TIMEOUT, metavar="S",
                   help=f"seconds each dynamic check may take before it counts as a hang (default {DEFAULT_TIMEOUT:g})")
    p.add_argument("--jobs", type=int, metavar="N", help="dynamic checks run at once (default: CPU count, >= 2)")
    p.set_defaults(func=cmd_validate)


def cmd_validate(args) -> int:
    from controller.checks import problems

    from ..api.arguments import JOBS, TIMEOUT
    from ..compliance import UsageError, render, to_text, validate
    from ..interrupt import INTERRUPT
    from ..output.files import file_problem, write_file

    prog = "cosim validate"
    found = problems([("--timeout", args.timeout, TIMEOUT), ("--jobs", args.jobs, JOBS)])
    problem = file_problem(args.report) if args.report else None
    if problem is not None:
        found.append(f"--report {args.report}: {problem}")
    if found:
        return fail(prog, found)
    try:
        report = validate(args.fmu, input_csv=args.input, reference_csv=args.reference, timeout=args.timeout,
                          jobs=args.jobs)
    except UsageError as e:
        return fail(prog, [str(e)])
    INTERRUPT.check()  # an interrupt is never reported as a verdict
    sys.stdout.write(to_text(report))
    if args.report:
        write_file(args.report, render(report, args.report))  # whole, and not at all after an interrupt
    return 0 if report.compliant else 1
