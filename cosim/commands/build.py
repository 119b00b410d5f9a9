"""``cosim build``: the plant FMU, or with ``--controller`` the controller FMU, into a folder."""
from __future__ import annotations

import argparse

from ..errors import ScenarioError
from .common import fail

BUILD_HELP = """\
Build the plant FMU (FMI 2.0 co-simulation) with pythonfmu and complete its modelDescription.

Writes into --out (default: the current folder): CableFmu.fmu, and the FMI cross-check files
CableFmu_in.csv, CableFmu_ref.csv, CableFmu_ref.opt and ReadMe.txt. The FMU's path is the
last line of stdout.

The FMU is self-contained: it carries the Python runtime its model needs, so it runs in any
FMI host on Linux x86-64 (glibc >= 2.35), with no Python installed. --light leaves the
runtime out (about 3 MB smaller): hosts without Python of their own then need the Python
this build ran with, at the same paths. A build that cannot carry the runtime writes nothing
and exits 1 with one line naming the cause; it never turns light by itself.

--fmi 3 builds the same plant as an FMI 3.0 co-simulation FMU instead, CableFmu3.fmu (arrays y,
v, d of size n, a structural parameter; time the independent variable), self-contained as the
FMI 2.0 one, with its cross-check files CableFmu3_in.csv, ... beside it (from the wheel no C compiler
is needed: it carries the FMI 3.0 launcher compiled); --light and --controller are FMI 2.0 only.

--controller [SCENARIO] (a file, or a shipped name such as robust: `cosim scenarios`) builds the controller FMU instead, CableController.fmu (inputs y1..yN,
output u; it carries numpy too, about 17 MB): the scenario's controller settings, model,
reference, step, start, initial.u and actuator (default: the paper's) become its parameters'
start values, and its plant.n its N (--masses must then be left out or agree).
"""


def add_parser(sub) -> None:
    p = sub.add_parser("build", help="build the plant FMU", description=BUILD_HELP,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--masses", type=int, default=None, help="number of lumped masses N (default 3)")
    p.add_argument("--out", default=".", help="output folder (default: the current folder)")
    p.add_argument("--light", action="store_true",
                   help="leave the Python runtime out: rely on the installed Python this build runs with")
    p.add_argument("--controller", nargs="?", const="", default=None, metavar="SCENARIO",
                   help="build the controller FMU, its parameters from SCENARIO (default: the paper's loop)")
    p.add_argument("--fmi", type=int, choices=(2, 3), default=2,
                   help="FMI version of the plant FMU: 2 (CableFmu.fmu, default) or 3 (CableFmu3.fmu)")
    p.set_defaults(func=cmd_build)


def cmd_build(args) -> int:
    from controller.checks import problems

    from ..api.arguments import MASSES

    from ..output.files import folder_problem

    masses = 3 if args.masses is None else args.masses
    found = problems([("--masses", masses, MASSES)])
    problem = folder_problem(args.out)  # before anything is built (build_fmu(out=...) checks the same)
    if problem is not None:
        found.append(f"--out {args.out}: {problem}")
    if args.fmi == 3 and (args.light or args.controller is not None):
        found.append(f"--fmi 3 builds the self-contained plant FMU only: leave out "
                     f"{'--light' if args.light else '--controller'} (FMI 2.0 only)")
    if found:
        return fail("cosim build", found)
    if args.fmi == 3:
        from plant_fmu.fmi3_build import build_fmu3

        from ..fmu_cache import checked_build

        print(checked_build(build_fmu3, args.out, masses).resolve())
        return 0
    if args.controller is not None:
        return _build_controller(args)
    from plant_fmu.build import build_fmu

    from ..fmu_cache import checked_build

    path = checked_build(build_fmu, args.out, masses, light=args.light)
    print(path.resolve())
    return 0


def _build_controller(args) -> int:
    """``cosim build --controller [SCENARIO]``: the controller FMU with the scenario's start values."""
    from ..scenario.named import load

    try:
        scenario = load(args.controller or None)
    except ScenarioError as e:
        return fail("cosim build", e.problems)
    if args.masses is not None and args.masses != scenario.n:
        return fail("cosim build", [f"--masses {args.masses} disagrees with plant.n = {scenario.n} of "
                                     f"{scenario.source}; leave --masses out with --controller"])
    from controller_fmu.build import build_controller_fmu, start_values

    from ..fmu_cache import checked_build

    path = checked_build(build_controller_fmu, args.out, scenario.n, start_values(scenario), light=args.light)
    print(path.resolve())
    return 0

