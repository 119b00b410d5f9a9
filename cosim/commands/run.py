"""``cosim run [SCENARIO]``: one closed loop (or open loop) into its run folder (:mod:`cosim.api.runs`)."""
from __future__ import annotations

import argparse
import sys

from ..errors import CosimError, ScenarioError
from ..interrupt import INTERRUPT
from .common import fail, interrupted, parse_overrides, print_path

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
bytes, metrics.json by its keys, and an interrupted run's .partial-<pid>) and refuses a DIR that holds anything else.
DIR is checked (it must be creatable or a writable folder) before anything runs.
--stop - start must be a whole number of --step (to within 1e-9 relative); another stop is
refused, naming the valid stops on either side.
Exit status: 0 done, 1 the run failed, 2 bad input (nothing written), 130 Ctrl-C,
143 SIGTERM (interrupted: nothing written).
"""


def add_parser(sub) -> None:
    from ..loop.backends import REGISTRY
    from ..scenario.budget import add_max_memory

    p = sub.add_parser("run", help="run the paper's loop or a scenario file", description=RUN_HELP,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("scenario", nargs="?", help="scenario TOML file or shipped name such as robust (`cosim scenarios`; "
                   "default: the paper's closed loop)")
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
    p.add_argument("--fmi", type=int, choices=(2, 3), default=2,
                   help="the plant FMU's FMI version: 2 (CableFmu.fmu, default) or 3 (CableFmu3.fmu, fmpy backend)")
    add_max_memory(p)
    p.set_defaults(func=cmd_run)


def cmd_run(args) -> int:
    from ..api.runs import plan_run

    prog = "cosim run"
    try:
        # the scenario, the memory budget and --out (no --out, or "": a new folder under ./runs/), checked in
        # this order before anything runs
        plan = plan_run(args.scenario, set=parse_overrides(args.set), step=args.step, stop=args.stop,
                        backend=args.backend, open_loop=args.open_loop is True, out=args.out or "",
                        force=args.force, figures=not args.no_figures, companion=not args.no_companion,
                        max_memory=args.max_memory, fmi_version=args.fmi)
    except ScenarioError as e:
        return fail(prog, e.problems)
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
        return interrupted(prog, out, writer)
    except ScenarioError as e:
        return interrupted(prog, out, writer) if INTERRUPT.pending else fail(prog, e.problems)
    except CosimError as e:
        return interrupted(prog, out, writer) if INTERRUPT.pending else fail(prog, [str(e)], status=1)
    return interrupted(prog, out, writer) if INTERRUPT.pending else 0



def _summary(m: dict) -> None:
    if m.get("open_loop"):
        osc = m.get("residual_oscillation_after_8s") or []
        print(f"open loop, {m['steps']} steps ({m['backend']}): peak-to-peak after 8 s "
              + ", ".join(f"y{i + 1} {v:.3f} m" for i, v in enumerate(osc)))
        return
    ctrl = m.get("controller", {})
    print(f"closed loop, {m['steps']} steps of {m['h']:g} s ({m['backend']}), law {ctrl.get('law')}, "
          f"gains {ctrl.get('gains_form')} {ctrl.get('kappa')}")
    if ctrl.get("robust"):  # issue 25: the reference it planned, and by how much the moves were stretched
        peak = ctrl.get("planned_peak_u")
        print(f"  planned reference  the moves and the transition stretched {ctrl.get('stretch', 1.0):.3f}x"
              + ("" if peak is None else f", planned peak |u| {peak:.3f} N") + "; e is against it")
        if ctrl.get("plan_within_bounds") is False:
            print(f"  warning: no plan fits the actuator's bound, even stretched {ctrl.get('stretch', 1.0):.3f}x "
                  "(the largest tried): the reference cannot be tracked within u_max", file=sys.stderr)
        if ctrl.get("sine_onsets"):
            print("  sine onset         the estimate corrected at t = "
                  + ", ".join(f"{t:.2f}" for t in ctrl.get("sine_onset_times", [])) + " s (docs/robust.md, section 1)")
        if ctrl.get("band_retuned"):
            print("  sine frequency     the band tuned to "
                  + ", ".join(f"{f:.4f} Hz at t = {t:.2f} s" for t, f in ctrl["band_retuned"]))
        if ctrl.get("back_offs"):
            print(f"  saturated          the loop backed off {ctrl['back_offs']} time(s) (eq. (R7)): its poles "
                  f"x{ctrl.get('surface_scale', 1.0):.3g}")
    if m.get("max_abs_error_after_transient") is not None:
        print(f"  max |e| after 2 s  {m['max_abs_error_after_transient']:.3e} m")
    print(f"  |e| at t = {m['stop_time']:g} s  {m['final_abs_error']:.3e} m")
    print(f"  peak |u|           {m['peak_abs_u']:.3f} N")
    if m.get("u_total_variation_late") is not None:
        print(f"  TV(u) on [8.5, 10] {m['u_total_variation_late']:.3g} N")
    print(f"  loop               {m['loop_seconds']:.3f} s ({m['us_per_step']:.1f} us/step)")

