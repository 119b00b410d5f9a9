"""``cosim``: one console script with subcommands. It parses arguments and calls the library.

A bad input (unknown option, bad scenario) prints one line per problem and exits
with status 2, writing nothing; a failed run exits with status 1. No traceback
reaches the user.
"""
from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from .errors import CosimError, ScenarioError

log = logging.getLogger("cosim")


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
  results.csv            time, y1..yN, v1..vN, F_ref, u, sigma, e (u in row n is held over [t_n, t_n+1))
  metrics.json           steps, loop_seconds, max_abs_error_after_transient (t >= 2 s), final_abs_error,
                         rms_error, peak_abs_u, u_total_variation_late ([8.5, 10] s), gains, backend
  scenario.toml          the resolved scenario: `cosim run DIR/scenario.toml` repeats the run
  fig2_open_loop.png     positions without control (open loop, or the companion run)
  fig3_4a_tracking.png, fig4b_error.png, fig5a_input.png, fig5b_sigma.png   (closed loop)
  results_open_loop.csv  the companion open-loop run (closed-loop runs only)
metrics.json is written last: a folder holding it holds a complete run.
"""


def _add_run(sub):
    p = sub.add_parser("run", help="run the paper's loop or a scenario file", description=RUN_HELP,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("scenario", nargs="?", help="scenario TOML file (default: the paper's closed loop)")
    p.add_argument("--out", help="output folder (default: a new folder under ./runs/)")
    p.add_argument("--step", type=float, help="communication step h [s] (default 1e-3)")
    p.add_argument("--stop", type=float, help="stop time [s] (default 10)")
    p.add_argument("--open-loop", action="store_true", default=None,
                   help="run Fig. 2: u = k (F* - 5.886) from the equilibrium")
    p.add_argument("--backend", choices=("fmpy", "libcosim", "inprocess"),
                   help="fmpy (default), libcosim (libcosimpy) or inprocess (pure model, no FMI)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override one scenario value, e.g. --set controller.W=3000 (repeatable)")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.add_argument("--no-companion", action="store_true", help="skip the open-loop companion run")
    p.set_defaults(func=cmd_run)


def cmd_run(args) -> int:
    from .scenario import load_scenario

    prog = "cosim run"
    try:
        scenario = load_scenario(args.scenario, args.set, step=args.step, stop=args.stop,
                                 backend=args.backend, open_loop=args.open_loop)
    except ScenarioError as e:
        return _fail(prog, e.problems)
    companion = None
    if not scenario.simulation["open_loop"] and not args.no_companion:
        companion = load_scenario(args.scenario, args.set, step=args.step, stop=args.stop,
                                  backend=args.backend, open_loop=True)
    from .output import default_out_dir
    from .runner import execute

    out = Path(args.out) if args.out else default_out_dir()
    try:
        metrics = execute(scenario, out, figures=not args.no_figures, companion=companion, progress=True)
    except ScenarioError as e:
        return _fail(prog, e.problems)
    except CosimError as e:
        return _fail(prog, [str(e)], status=1)
    except KeyboardInterrupt:
        print(f"{prog}: interrupted; nothing was written to {out}", file=sys.stderr)
        return 130
    _summary(metrics)
    print(out)
    return 0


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
"""


def _add_build(sub):
    p = sub.add_parser("build", help="build the plant FMU", description=BUILD_HELP,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--masses", type=int, default=3, help="number of lumped masses N (default 3)")
    p.add_argument("--out", default=".", help="output folder (default: the current folder)")
    p.set_defaults(func=cmd_build)


def cmd_build(args) -> int:
    if args.masses < 1 or args.masses > 40:
        return _fail("cosim build", [f"--masses must be an integer >= 1 and <= 40, got {args.masses}"])
    from plant_fmu.build import build_fmu

    path = build_fmu(args.out, args.masses)
    print(path.resolve())
    return 0


# -- main ------------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="cosim", description="Flatness-based sliding-mode control of a flexible cable, "
                                                "with the plant as an FMI 2.0 co-simulation FMU.")
    parser.add_argument("-v", "--verbose", action="store_true", help="log FMU messages and debug output")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    _add_run(sub)
    _add_build(sub)
    for extra in ("validate", "sweep"):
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
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    if args.command is None:
        parser.print_help()
        return 2
    try:
        return args.func(args)
    except KeyboardInterrupt:
        print("cosim: interrupted", file=sys.stderr)
        return 130
    except (CosimError, OSError) as e:
        print(f"cosim {args.command}: error: {e}", file=sys.stderr)
        return 1
    except Exception as e:  # a bug: one line for the user, the traceback with -v
        if args.verbose:
            raise
        print(f"cosim {args.command}: internal error: {type(e).__name__}: {e} (rerun with -v for details)",
              file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
