"""``offboardd check-config [FILE]``: validate a config file the way the daemon would load it."""

from __future__ import annotations

import argparse
import sys

import yaml

from daemon import exitcodes
from daemon.config import DEFAULT_PATH, Config, ConfigError, as_dict, load_config, resolve_path, socket_path
from daemon.control.params import to_px4

help = "validate a config file (exit 0 valid, 78 invalid)"
description = f"""Validate an offboardd config file and print a summary, or the first error as
FILE: key.path: reason (line N).

Without FILE this checks what `offboardd run` would load: {DEFAULT_PATH} when it
exists, else the built-in defaults. The built-in gain profiles ship inside the package
(daemon/profiles/*.yaml); a file's `profiles:` section may extend them. A commented example
with every key is config/offboardd.yaml in the source tree."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", nargs="?", metavar="FILE",
                        help=f"config file to check (default: {DEFAULT_PATH} if it exists, else the built-in defaults)")
    parser.add_argument("--dump", action="store_true",
                        help="print the effective configuration (every key, profiles in PX4 units) as YAML")
    parser.add_argument("-q", "--quiet", action="store_true", help="print nothing when valid")


def summary(cfg: Config) -> str:
    active = cfg.params()
    px4 = to_px4(active)
    lines = [
        f"OK {cfg.source}",
        f"  connection  {cfg.connection.url}",
        f"  control     {cfg.control.rate_hz:g} Hz, profile {cfg.control.profile}"
        f" (MPC_THR_HOVER {px4['MPC_THR_HOVER']:g}, MPC_XY_P {px4['MPC_XY_P']:g},"
        f" MPC_XY_VEL_P_ACC {px4['MPC_XY_VEL_P_ACC']:g}, OFB_DRAG_XY {px4['OFB_DRAG_XY']:g})",
        f"  failsafe    position stale {cfg.failsafe.position_stale_s:g} s, loop stall {cfg.failsafe.loop_stall_s:g} s,"
        f" geofence {'on' if cfg.failsafe.geofence.enabled else 'off'}"
        f" N{list(cfg.failsafe.geofence.north_m)} E{list(cfg.failsafe.geofence.east_m)} D{list(cfg.failsafe.geofence.down_m)} m",
        f"  rc          map from {cfg.rc.source}, mode switch {'channel ' + str(cfg.rc.mode_switch) if cfg.rc.mode_switch else 'none'}",
        f"  socket      {socket_path(cfg)} (mode {cfg.socket.mode:o})",
        f"  log         {cfg.log.level}, {cfg.log.format}, flight logs {cfg.log.flight_log_dir or 'off'}",
        "  profiles    " + ", ".join(
            f"{n}{' *' if n == cfg.control.profile else ''}" for n in sorted(cfg.profiles)),
    ]
    return "\n".join(lines)


def main(args: argparse.Namespace) -> int:
    path = resolve_path(args.file)
    try:
        cfg = load_config(path)
    except ConfigError as exc:
        print(f"offboardd check-config: {exc}", file=sys.stderr)
        return exitcodes.CONFIG
    if args.dump:
        sys.stdout.write(yaml.safe_dump(as_dict(cfg), sort_keys=False, default_flow_style=False))
    elif not args.quiet:
        if path is None and args.file is None:
            print(f"({DEFAULT_PATH} does not exist: built-in defaults)")
        print(summary(cfg))
    return exitcodes.OK
