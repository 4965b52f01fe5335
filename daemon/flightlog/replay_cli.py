"""``offboardd replay LOG [--profile NAME]``: re-run the control law over a flight log."""

from __future__ import annotations

import argparse
import sys

from daemon import exitcodes
from daemon.flightlog.reader import FlightLogError, load_flight

help = "re-run the control law over a flight log and compare with what was flown"
description = """Run the position controller over the logged inputs of LOG (vehicle state,
ControlInput, dt, gains) and compare its output with what was flown.

Without --profile the flown gains are used (including changes made in flight): the output
must be identical to float rounding, a determinism check (exit 1 if it is not). With
--profile NAME (from --config FILE, or what `offboardd run` would load) the side-by-side
difference shows what those gains would have commanded over the same states (open loop).

exit: 0 identical / replay ran, 1 determinism check failed, 65 corrupt or truncated log,
78 bad config or unknown profile."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("log", metavar="LOG", help="a .ulg flight log written by offboardd")
    parser.add_argument("--profile", metavar="NAME", help="replay with this gain profile instead of the flown gains")
    parser.add_argument("--config", metavar="FILE", help="config file holding the profiles (default: as `offboardd run`)")
    parser.add_argument("--plot", metavar="OUT.png", help="also plot flown vs replayed output (needs matplotlib)")
    parser.add_argument("--allow-truncated", action="store_true",
                        help="replay what a log cut short (crash, full disk) holds instead of refusing it")


def main(args: argparse.Namespace) -> int:
    params = None
    label = "flown"
    if args.profile is not None or args.config is not None:
        from daemon.config import ConfigError, load_default

        try:
            cfg = load_default(args.config)
            if args.profile is not None:
                params = cfg.params(args.profile)
                label = f"profile {args.profile} ({cfg.source})"
        except ConfigError as exc:
            print(f"offboardd replay: {exc}", file=sys.stderr)
            return exitcodes.CONFIG
        except KeyError as exc:
            print(f"offboardd replay: {exc.args[0] if exc.args else exc}", file=sys.stderr)
            return exitcodes.CONFIG
    try:
        flight = load_flight(args.log, allow_truncated=args.allow_truncated)
        from daemon.flightlog.replay import replay, summary

        result = replay(flight, params)
    except FlightLogError as exc:
        print(f"offboardd replay: {exc}", file=sys.stderr)
        if exc.truncated:
            print("  (cut short, e.g. by a crash or a full disk: --allow-truncated uses what it holds)", file=sys.stderr)
        return exitcodes.DATAERR
    except ValueError as exc:  # e.g. a log without gains and no --profile
        print(f"offboardd replay: {exc}", file=sys.stderr)
        return exitcodes.DATAERR
    if params is not None and result.same_params:
        label += ": the same gains as flown"
    print(summary(result, label))
    if args.plot:
        from daemon.flightlog.plot import PlotUnavailable, plot_replay

        try:
            plot_replay(result, args.plot)
        except PlotUnavailable as exc:
            print(f"offboardd replay: {exc}", file=sys.stderr)
            return exitcodes.UNAVAILABLE
        print(f"plot: {args.plot}")
    if result.same_params and not result.identical:
        return exitcodes.FAILURE
    return exitcodes.OK
