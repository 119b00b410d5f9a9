"""``cosim``: one console script with subcommands. It parses arguments and calls the library.

A bad input (unknown option, bad scenario) prints one line per problem and exits
with status 2, writing nothing; a failed run exits with status 1; Ctrl-C or SIGTERM
exits with status 130 or 143 (see :mod:`cosim.interrupt`). No traceback reaches the user.
"""
from __future__ import annotations

import argparse
import logging
import os
import sys
from pathlib import Path

from .errors import CosimError, ScenarioError
from .interrupt import INTERRUPT

log = logging.getLogger("cosim")
COMMANDS = ("run", "build", "validate", "sweep", "export")


class _Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one line and exit status 2."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _fail(prog: str, problems, status: int = 2):
    for p in problems:
        print(f"{prog}: error: {p}", file=sys.stderr)
    return status


# -- run -------------------------------------------------------------------------------------
RUN_HELP = """\
Run one closed loop (or open loop) and write its folder.

With no scenario it runs the paper's closed loop (section 4): y3 = 6.05, y2 = 4.95,
y1 = 2.95, velocities 0, u(0) = 0, h = 1e-3 s, to t = 10 s, with the fmpy backend;
it also runs the open-loop companion (u = k (F* - 5.886)) for Fig. 2.

Writes to --out (default: a new folder under ./runs/, printed as the last line):
  results.csv            time, y1..yN, v1..vN, F_ref, u, u_cmd, sigma, e (u in row n is held over
                         [t_n, t_n+1); u_cmd, closed loop only, is the command before [actuator] and
                         simulation.input_delay)
  metrics.json           steps, loop_seconds, max_abs_error_after_transient (t >= 2 s), final_abs_error,
                         rms_error, peak_abs_u, u_total_variation_late ([8.5, 10] s), gains, backend, version
  scenario.toml          the resolved scenario: `cosim run DIR/scenario.toml` repeats the run
  fig2_open_loop.png     positions without control (open loop, or the companion run)
  fig3_4a_tracking.png, fig4b_error.png, fig5a_input.png, fig5b_sigma.png   (closed loop)
  results_open_loop.csv  the companion open-loop run (closed-loop runs only)
A folder holding metrics.json holds one complete run: files are written into
.DIR.partial-<pid> beside DIR, which is renamed to DIR when the run is complete.
A DIR that is not empty is refused (exit 2) unless --force is given; --force first clears
what an earlier run wrote there (the files above, each checked to be a run's by its first
bytes, and an interrupted run's .partial-<pid>) and refuses a DIR that holds anything else.
DIR is checked (it must be creatable or a writable folder) before anything runs.
--stop - start must be a whole number of --step (to within 1e-9 relative); another stop is
refused, naming the valid stops on either side.
Exit status: 0 done, 1 the run failed, 2 bad input (nothing written), 130 Ctrl-C,
143 SIGTERM (interrupted: nothing written).
"""


def _add_run(sub):
    from .backends import REGISTRY
    from .budget import add_max_memory

    p = sub.add_parser("run", help="run the paper's loop or a scenario file", description=RUN_HELP,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("scenario", nargs="?", help="scenario TOML file (default: the paper's closed loop)")
    p.add_argument("--out", metavar="DIR", help="output folder (default: a new folder under ./runs/)")
    p.add_argument("--force", action="store_true",
                   help="replace the earlier run in a non-empty --out (only its run files may be there)")
    p.add_argument("--step", type=float, help="communication step h [s] (default 1e-3)")
    p.add_argument("--stop", type=float, help="stop time [s] (default 10)")
    p.add_argument("--open-loop", action="store_true", default=None,
                   help="run Fig. 2: u = k (F* - 5.886) from the equilibrium")
    p.add_argument("--backend", choices=tuple(REGISTRY),
                   help=", ".join(b.describe for b in REGISTRY.values()))
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override one scenario value, e.g. --set controller.W=3000 (repeatable)")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.add_argument("--no-companion", action="store_true", help="skip the open-loop companion run")
    add_max_memory(p)
    p.set_defaults(func=cmd_run)


def cmd_run(args) -> int:
    from .api_run import plan_run

    prog = "cosim run"
    try:
        # the scenario, the memory budget and --out (no --out, or "": a new folder under ./runs/), checked in
        # this order before anything runs
        plan = plan_run(args.scenario, set=parse_overrides(args.set), step=args.step, stop=args.stop,
                        backend=args.backend, open_loop=args.open_loop is True, out=args.out or "",
                        force=args.force, figures=not args.no_figures, companion=not args.no_companion,
                        max_memory=args.max_memory)
    except ScenarioError as e:
        return _fail(prog, e.problems)
    writer = plan.writer
    out = writer.out
    try:
        run = plan.execute(progress=True)  # what cosim.api.run does
        # an interrupt while the run was published or the summary printed still ends as one
        with INTERRUPT.deferred():
            _summary(run.metrics)
            out = writer.out  # the path that leads to the folder written
            print_path(out)
    except KeyboardInterrupt:
        return _interrupted(prog, out, writer)
    except ScenarioError as e:
        return _interrupted(prog, out, writer) if INTERRUPT.pending else _fail(prog, e.problems)
    except CosimError as e:
        return _interrupted(prog, out, writer) if INTERRUPT.pending else _fail(prog, [str(e)], status=1)
    return _interrupted(prog, out, writer) if INTERRUPT.pending else 0


def parse_overrides(items) -> dict:
    """``["controller.W=3000", ...]`` -> ``{"controller.W": 3000, ...}``: values are TOML, bare words strings."""
    from .api_args import DOTTED_KEY, require
    from .scenario import tomllib

    out = {}
    for text in items:
        if "=" not in text:
            raise ScenarioError(f"--set {text!r}: expected key=value, e.g. controller.W=3000")
        key, raw = (part.strip() for part in text.split("=", 1))
        require([("--set key", key, DOTTED_KEY)])
        try:
            out[key] = tomllib.loads(f"v = {raw}")["v"]
        except (ValueError, RecursionError):  # not TOML (TOMLDecodeError is a ValueError): a bare word
            out[key] = raw
    return out


def print_path(path) -> None:
    """Print ``path`` as its bytes: a name that is not UTF-8 is printed as the shell can open it."""
    try:
        print(path)
    except UnicodeEncodeError:  # stdout is strict UTF-8 (in a UTF-8 locale): the bytes, as the file system has them
        sys.stdout.flush()
        sys.stdout.buffer.write(os.fsencode(path) + b"\n")
        sys.stdout.buffer.flush()


def _interrupted(prog: str, out: Path, writer) -> int:
    """Say what an interrupted run left in ``out``; the exit status 130 (SIGINT) or 143 (SIGTERM)."""
    leftovers = [] if writer is None else writer.leftovers()
    if writer is not None and writer.published:
        left = f"the run had finished: {out} holds it complete"
    elif leftovers:
        left = f"nothing was published to {out}, but {', '.join(map(str, leftovers))} is left: delete it"
    elif writer is not None and writer.existed:
        left = f"nothing was written; {out} is as it was"
    else:
        left = f"nothing was written ({out} was not made)"
    print(f"{prog}: interrupted ({INTERRUPT.name}); {left}", file=sys.stderr)
    return INTERRUPT.status


def _summary(m: dict) -> None:
    if m.get("open_loop"):
        osc = m.get("residual_oscillation_after_8s") or []
        print(f"open loop, {m['steps']} steps ({m['backend']}): peak-to-peak after 8 s "
              + ", ".join(f"y{i + 1} {v:.3f} m" for i, v in enumerate(osc)))
        return
    ctrl = m.get("controller", {})
    print(f"closed loop, {m['steps']} steps of {m['h']:g} s ({m['backend']}), law {ctrl.get('law')}, "
          f"gains {ctrl.get('gains_form')} {ctrl.get('kappa')}")
    if m.get("max_abs_error_after_transient") is not None:
        print(f"  max |e| after 2 s  {m['max_abs_error_after_transient']:.3e} m")
    print(f"  |e| at t = {m['stop_time']:g} s  {m['final_abs_error']:.3e} m")
    print(f"  peak |u|           {m['peak_abs_u']:.3f} N")
    if m.get("u_total_variation_late") is not None:
        print(f"  TV(u) on [8.5, 10] {m['u_total_variation_late']:.3g} N")
    print(f"  loop               {m['loop_seconds']:.3f} s ({m['us_per_step']:.1f} us/step)")


# -- build -----------------------------------------------------------------------------------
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

--controller [SCENARIO] builds the controller FMU instead, CableController.fmu (inputs y1..yN,
output u; it carries numpy too, about 17 MB): the scenario's controller settings, model,
reference, step, start, initial.u and actuator (default: the paper's) become its parameters'
start values, and its plant.n its N (--masses must then be left out or agree).
"""


def _add_build(sub):
    p = sub.add_parser("build", help="build the plant FMU", description=BUILD_HELP,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--masses", type=int, default=None, help="number of lumped masses N (default 3)")
    p.add_argument("--out", default=".", help="output folder (default: the current folder)")
    p.add_argument("--light", action="store_true",
                   help="leave the Python runtime out: rely on the installed Python this build runs with")
    p.add_argument("--controller", nargs="?", const="", default=None, metavar="SCENARIO",
                   help="build the controller FMU, its parameters from SCENARIO (default: the paper's loop)")
    p.set_defaults(func=cmd_build)


def cmd_build(args) -> int:
    from controller.checks import problems

    from .api_args import MASSES

    from .output import folder_problem

    masses = 3 if args.masses is None else args.masses
    found = problems([("--masses", masses, MASSES)])
    problem = folder_problem(args.out)  # before anything is built (build_fmu(out=...) checks the same)
    if problem is not None:
        found.append(f"--out {args.out}: {problem}")
    if found:
        return _fail("cosim build", found)
    if args.controller is not None:
        return _build_controller(args)
    from plant_fmu.build import build_fmu

    from .fmu_cache import checked_build

    path = checked_build(build_fmu, args.out, masses, light=args.light)
    print(path.resolve())
    return 0


def _build_controller(args) -> int:
    """``cosim build --controller [SCENARIO]``: the controller FMU with the scenario's start values."""
    from .scenario import load_scenario

    try:
        scenario = load_scenario(args.controller or None)
    except ScenarioError as e:
        return _fail("cosim build", e.problems)
    if args.masses is not None and args.masses != scenario.n:
        return _fail("cosim build", [f"--masses {args.masses} disagrees with plant.n = {scenario.n} of "
                                     f"{scenario.source}; leave --masses out with --controller"])
    from controller_fmu.build import build_controller_fmu, start_values

    from .fmu_cache import checked_build

    path = checked_build(build_controller_fmu, args.out, scenario.n, start_values(scenario), light=args.light)
    print(path.resolve())
    return 0


# -- main ------------------------------------------------------------------------------------
class _Version(argparse.Action):
    """``--version``: the package version (the one in metrics.json and the FMU), read only when asked."""

    def __init__(self, option_strings, dest, **kwargs):
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, **kwargs)

    def __call__(self, parser, namespace, values, option_string=None):
        from fmu_kit.build import package_version

        print(f"cosim (cable-cosim) {package_version()}")
        parser.exit(0)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="cosim", description="Flatness-based sliding-mode control of a flexible cable, "
                                                "with the plant as an FMI 2.0 co-simulation FMU.")
    parser.add_argument("-v", "--verbose", action="store_true", help="log FMU messages and debug output")
    parser.add_argument("--version", action=_Version, help="print the cable-cosim version and exit")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    _add_run(sub)
    _add_build(sub)
    for extra in COMMANDS[2:]:
        mod = _optional_command(extra)
        if mod is not None:
            mod.add_parser(sub)
    return parser


def _optional_command(name):
    import importlib

    try:
        return importlib.import_module(f"cosim.cmd_{name}")
    except ModuleNotFoundError as e:
        if e.name != f"cosim.cmd_{name}":
            raise
        return None


def main(argv=None) -> int:
    # Ctrl-C and SIGTERM are recorded (cosim.interrupt), so that no command reports success after one; the
    # handlers come first, before the commands' modules (numpy, ...) are imported
    with INTERRUPT.handlers():
        try:
            parser = build_parser()
            args = parser.parse_args(argv)
        except KeyboardInterrupt:
            words = [w for w in (sys.argv[1:] if argv is None else argv) if w in COMMANDS][:1]
            print(f"cosim{''.join(' ' + w for w in words)}: interrupted ({INTERRUPT.name}); nothing was written",
                  file=sys.stderr)
            return INTERRUPT.status
        logging.basicConfig(level=logging.DEBUG if args.verbose else logging.WARNING,
                            format="%(levelname)s %(name)s: %(message)s")
        if args.command is None:
            parser.print_help()
            return 2
        try:
            status = args.func(args)
            if not INTERRUPT.pending or status == INTERRUPT.status:  # the command told of the interrupt
                return status
        except KeyboardInterrupt:
            pass
        except (CosimError, OSError) as e:
            if not INTERRUPT.pending:
                print(f"cosim {args.command}: error: {e}", file=sys.stderr)
                return 1
        except MemoryError:
            if not INTERRUPT.pending:
                print(f"cosim {args.command}: error: out of memory: the machine has less free memory than "
                      f"--max-memory allowed; lower it, or the steps", file=sys.stderr)
                return 1
        except Exception as e:  # a bug: one line for the user, the traceback with -v
            if not INTERRUPT.pending:
                if args.verbose:
                    raise
                print(f"cosim {args.command}: internal error: {type(e).__name__}: {e} (rerun with -v for details)",
                      file=sys.stderr)
                return 1
        print(f"cosim {args.command}: interrupted ({INTERRUPT.name})", file=sys.stderr)
        return INTERRUPT.status


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
