"""``cosim export [SCENARIO] --out DIR``: the loop as an SSP 1.0 system and an OSP file (:mod:`cosim.loop.system_export`)."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..output.run_folder import RunWriter, zip_holding
from .common import fail, parse_overrides

EXPORT_HELP = """\
Write the closed loop as a standard co-simulation system: the plant FMU and the controller
FMU, wired plant.y_i -> controller.y_i and controller.u -> plant.u, with the scenario's values.

Writes into --out:
  CableLoop.ssp           SSP 1.0 archive: SystemStructure.ssd (connections, DefaultExperiment
                          with libcosim's fixed-step annotation, the scenario's values as the inline
                          parameter set "scenario" of each component) and resources/plant.fmu,
                          resources/controller.fmu, resources/disturbance.fmu
  OspSystemStructure.xml  the same system in libcosim's format, with the FMUs beside it
  plant.fmu, controller.fmu, disturbance.fmu
                          the FMUs, rebuilt with the scenario's values as their own start values
                          (a reader that applies no parameter set runs the scenario too), and the
                          source of the plant's disturbance inputs d1..dN (all 0)
  CableLoop.fmu           with --fmu: the closed loop as one FMI 2.0 co-simulation FMU (plant and
                          controller in one self-contained model, the scenario's values as its
                          start values, stepped with h only), inputs d1..dN, outputs y1..yN, u,
                          sigma, F_ref, v1_hat..vN_hat
The path of CableLoop.ssp is the last line of stdout. Run it with, e.g.,
  ecos simulate --path CableLoop.ssp --stepSize 0.001 --stopTime 10
  (libcosimpy) CosimExecution.from_ssp_file("CableLoop.ssp", step_size=1_000_000)
  (fmpy) simulate_fmu("CableLoop.fmu", stop_time=10, step_size=0.001)
A fixed-step master moves the controller's output to the plant one step later: the system
runs `cosim run --set simulation.input_delay=1` of the same scenario, and the scenario is read
as the backend libcosim-ssp runs it (simulation.input_delay = 1, which the controller's
estimators then account for unless controller.input_delay says otherwise).

Not expressible (exit 2): noise (noise.std > 0), [[disturbance]], simulation.open_loop,
gains given as a list (controller.gains_form "roots" or "coefficients"), and what libcosim
cannot run (simulation.start != 0, a step that is not a whole number of nanoseconds).
Files are staged beside DIR and renamed into place when complete. A DIR that is not empty
is refused unless --force is given, which replaces an earlier export there and refuses a DIR
that holds anything else.
Exit status: 0 done, 1 failed, 2 bad input (nothing written), 130 Ctrl-C, 143 SIGTERM.
"""

# what an export writes, each by what it holds; --force clears these and nothing else (a user's own FMU, zip
# or XML file of one of these names is refused)
EXPORT_FILES = {"CableLoop.ssp": zip_holding("SystemStructure.ssd", b"CableLoop"),
                "OspSystemStructure.xml": b'<?xml version="1.0" encoding="UTF-8"?>\n<OspSystemStructure',
                "plant.fmu": zip_holding("modelDescription.xml", b'modelName="CableFmu"'),
                "controller.fmu": zip_holding("modelDescription.xml", b'modelName="CableController"'),
                "disturbance.fmu": zip_holding("modelDescription.xml", b'modelName="CableDisturbance"'),
                "CableLoop.fmu": zip_holding("modelDescription.xml", b'modelName="CableLoop"')}


class ExportWriter(RunWriter):
    """:class:`~cosim.output.run_folder.RunWriter` for an export folder: the system archive is the last file in."""

    files = EXPORT_FILES
    last = "CableLoop.ssp"


def add_parser(sub) -> None:
    p = sub.add_parser("export", help="write the loop as an SSP system (and libcosim's OSP file)",
                       description=EXPORT_HELP, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("scenario", nargs="?", help="scenario TOML file or shipped name such as robust (`cosim scenarios`; "
                   "default: the paper's closed loop)")
    p.add_argument("--out", metavar="DIR", required=True, help="output folder")
    p.add_argument("--force", action="store_true", help="replace an earlier export in a non-empty --out")
    p.add_argument("--fmu", action="store_true", help="also write CableLoop.fmu, the loop as one FMU "
                   "(input_delay = 1, as the SSP)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override one scenario value, e.g. --set plant.m_c=0.12 (repeatable)")
    p.set_defaults(func=cmd_export)


def cmd_export(args) -> int:
    from ..errors import ScenarioError
    from ..loop.system_export import export_problems, export_system, scenario_fmus
    from ..loop.system_fmu import write_loop_fmu
    from ..scenario.named import load

    prog = "cosim export"
    try:
        # the scenario as the system runs it: a fixed-step master delays the input one step
        scenario = load(args.scenario, {**parse_overrides(args.set), "simulation.backend": "libcosim-ssp"})
        problems = export_problems(scenario)
        if problems:
            raise ScenarioError(problems)
        writer = ExportWriter(Path(args.out), force=args.force)  # checks --out before anything is built
    except ScenarioError as e:
        return fail(prog, e.problems)
    plant, controller = scenario_fmus(scenario)
    try:
        stage = writer.open()
        export_system(scenario, stage, plant, controller)
        if args.fmu:
            write_loop_fmu(scenario, stage)
        writer.publish()
    except ScenarioError as e:
        writer.discard()
        return fail(prog, e.problems)
    except BaseException:
        writer.discard()
        raise
    out = writer.out  # the path that leads to the folder written
    system, *others = EXPORT_FILES
    for name in others:
        if (out / name).is_file():
            print(out / name)
    print(out / system)
    sys.stdout.flush()
    return 0
