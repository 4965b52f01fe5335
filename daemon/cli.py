"""The ``offboardd`` command line.

Each subcommand lives in its own module, which exposes ``help`` (one line),
``add_arguments(parser)`` and ``main(args) -> int``. This file only dispatches, so that the
modules stay independent and ``offboardd --help`` lists all of them.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from daemon import __version__, exitcodes

# name -> module. Order is the order shown in --help.
SUBCOMMANDS: dict[str, str] = {
    "run": "daemon.service.cli",
    "ctl": "daemon.ctl",
    "sim": "daemon.sim.cli",
    "demo": "daemon.demo",
    "check-config": "daemon.config_cli",
    "plot": "daemon.flightlog.plot_cli",
    "replay": "daemon.flightlog.replay_cli",
}

EPILOG = """exit status (sysexits):
  0   success
  1   a flight or check ran and failed
  64  usage error (bad command line)
  65  bad input data (e.g. a corrupt flight log)
  69  unavailable (no vehicle, daemon not running)
  70  internal software error
  73  an output file could not be created (plot, demo)
  78  configuration error
"""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # argparse exits 2; sysexits says 64
        self.print_usage(sys.stderr)
        self.exit(exitcodes.USAGE, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="offboardd",
        description="Fly a PX4 multicopter from a companion computer through MAVSDK offboard.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"offboardd {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name, module_name in SUBCOMMANDS.items():
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name and module_name.startswith(exc.name):
                continue  # subcommand not built yet
            raise
        p = sub.add_parser(
            name,
            help=module.help,
            description=getattr(module, "description", module.help),
            epilog=EPILOG,
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        module.add_arguments(p)
        p.set_defaults(_main=module.main)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "_main", None):
        parser.print_help(sys.stderr)
        return exitcodes.USAGE
    try:
        return int(args._main(args) or 0)
    except KeyboardInterrupt:
        return 130
