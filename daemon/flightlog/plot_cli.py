"""``offboardd plot LOG [-o out.png]``: the tuning plots of a flight log."""

from __future__ import annotations

import argparse
import os
import sys

from daemon import exitcodes
from daemon.flightlog.reader import FlightLogError, load_flight

help = "plot a flight log: setpoint vs actual per axis, failsafe events, loop timing"
description = """Plot a flight log written by offboardd: position, velocity, acceleration,
attitude and thrust (setpoint vs actual, per axis), the P/I/D terms, hover thrust, flags and a
loop-timing panel; failsafe events are red lines, mode and supervisor changes grey ones.
Needs matplotlib (pip install 'offboardd[plot]').

exit: 0 written, 65 corrupt or truncated log, 69 matplotlib missing, 73 cannot write OUT."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("log", metavar="LOG", help="a .ulg flight log written by offboardd")
    parser.add_argument("-o", "--output", metavar="OUT.png", help="output image (default: LOG with .png)")
    parser.add_argument("--allow-truncated", action="store_true",
                        help="plot what a log cut short (crash, full disk) holds instead of refusing it")


def main(args: argparse.Namespace) -> int:
    out = args.output or os.path.splitext(args.log)[0] + ".png"
    try:
        flight = load_flight(args.log, allow_truncated=args.allow_truncated)
    except FlightLogError as exc:
        print(f"offboardd plot: {exc}", file=sys.stderr)
        if exc.truncated:
            print("  (cut short, e.g. by a crash or a full disk: --allow-truncated uses what it holds)", file=sys.stderr)
        return exitcodes.DATAERR
    from daemon.flightlog.plot import PlotUnavailable, plot_flight

    try:
        plot_flight(flight, out)
    except PlotUnavailable as exc:
        print(f"offboardd plot: {exc}", file=sys.stderr)
        return exitcodes.UNAVAILABLE
    except ValueError as exc:
        print(f"offboardd plot: {exc}", file=sys.stderr)
        return exitcodes.DATAERR
    except OSError as exc:
        print(f"offboardd plot: cannot write {out}: {exc.strerror or exc}", file=sys.stderr)
        return 73  # EX_CANTCREAT
    print(out)
    return exitcodes.OK
