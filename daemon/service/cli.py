"""``offboardd run``: the daemon."""

from __future__ import annotations

import argparse
import asyncio
import sys

from daemon import exitcodes

help = "run the daemon: connect to PX4, serve the control socket, fly when engaged"
description = (
    "Connect to the autopilot through MAVSDK, serve the control socket and, once engaged by a "
    "command, fly the vehicle with the position controller (attitude + thrust offboard). "
    "SIGTERM/SIGINT: Hold first if engaged, then exit. SIGHUP: reload the config (validated first)."
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", metavar="FILE", help="config file (default /etc/offboardd/offboardd.yaml if present, else built-ins)")
    p.add_argument("--profile", metavar="NAME", help="gain profile to fly (overrides control.profile)")
    p.add_argument("--connect", metavar="URL", help="MAVSDK connection URL (overrides connection.url), e.g. udpin://0.0.0.0:14540 or serial:///dev/ttyAMA0:921600")
    p.add_argument("--socket", metavar="PATH", help="control socket path (overrides socket.path)")


def main(args: argparse.Namespace) -> int:
    from daemon.config import ConfigError, load_default, resolve_path
    from daemon.logging_setup import setup_from_config

    path = resolve_path(args.config)
    try:
        cfg = load_default(args.config).with_overrides(profile=args.profile, url=args.connect)
    except ConfigError as e:
        print(f"offboardd run: {e}", file=sys.stderr)
        return exitcodes.CONFIG
    setup_from_config(cfg.log)
    from daemon.service.app import App
    from daemon.service.socket_server import SocketRefused

    try:
        app = App(cfg, path, socket_path=args.socket, overrides={"profile": args.profile, "url": args.connect})
        return asyncio.run(app.run())
    except SocketRefused as e:  # a world-accessible mode, a path taken by another user or a live daemon
        print(f"offboardd run: {e}", file=sys.stderr)
        return e.exit_code
    except (RuntimeError, OSError) as e:  # another daemon on the socket, no permission for its directory
        print(f"offboardd run: {e}", file=sys.stderr)
        return exitcodes.UNAVAILABLE
    except KeyboardInterrupt:
        return 0
