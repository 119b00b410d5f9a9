"""``cosim``: one console script with subcommands. It parses arguments and calls the library.

A bad input (unknown option, bad scenario) prints one line per problem and exits
with status 2, writing nothing; a failed run exits with status 1; Ctrl-C or SIGTERM
exits with status 130 or 143 (see :mod:`cosim.interrupt`). No traceback reaches the user.
Each command is a module of :mod:`cosim.commands`; this is the entry point, ``main``.
"""
from __future__ import annotations

import argparse
import logging
import sys

from .errors import CosimError
from .interrupt import INTERRUPT

log = logging.getLogger("cosim")
COMMANDS = ("run", "build", "validate", "sweep", "export", "scenarios")


class _Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one line and exit status 2."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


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
    # imported here, after main() has installed the signal handlers
    from .commands import build, export, run, scenarios, sweep, validate

    for command in (run, build, validate, sweep, export, scenarios):  # the order of COMMANDS, as --help lists them
        command.add_parser(sub)
    return parser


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
