"""``cosim scenarios``: the shipped scenarios and sweep specs, each name with its first comment line."""
from __future__ import annotations

import argparse

SCENARIOS_HELP = """\
List the scenarios and sweep specs shipped with cosim, one a line: the name, then the first
line of its comment. A name is what `cosim run NAME`, `cosim export NAME`, `cosim build
--controller NAME`, `cosim sweep NAME` (the sweep-* specs), cosim.run("NAME") and
cosim.sweep("NAME") take. A text holding a '/' or ending in .toml is a file's path instead.
--path prints where each file is (to copy one and edit it).
"""


def add_parser(sub) -> None:
    p = sub.add_parser("scenarios", help="list the shipped scenarios and sweep specs by name",
                       description=SCENARIOS_HELP, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--path", action="store_true", help="print each file's path after its name")
    p.set_defaults(func=cmd_scenarios)


def cmd_scenarios(args) -> int:
    from ..scenario.named import SHIPPED, names, summary

    listed = names()
    width = max(map(len, listed))
    for name in listed:
        where = f"  ({SHIPPED / name}.toml)" if args.path else ""
        print(f"{name:<{width}}  {summary(name)}{where}")
    return 0
