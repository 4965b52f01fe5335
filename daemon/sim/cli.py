"""``offboardd sim``: a simulated PX4 quadrotor on real MAVLink 2 over UDP.

Ports follow PX4 SITL: the onboard link sends to 127.0.0.1:14540+N from 14580+N (MAVSDK:
``udpin://0.0.0.0:14540``), the ground-station link sends to 127.0.0.1:14550 from 18570+N, for
``--instance N``. The control channel (JSON lines, see daemon/sim/control_channel.py) listens on
127.0.0.1:14700+N. When serving, one JSON line goes to stdout:
``{"sim_ready": {"mavlink_bind": ..., "mavlink_target": ..., "gcs_bind": ..., "gcs_target": ...,
"control_port": ..., "pid": ...}}``; logs go to stderr.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import selectors
import signal
import sys
from typing import Any

from daemon import exitcodes

help = "run the built-in simulated PX4 quadrotor (MAVLink 2 over UDP)"
description = __doc__


def _port(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"port must be an integer, got {text!r}") from None
    if not 0 <= v <= 65535:
        raise argparse.ArgumentTypeError(f"port must be in 0..65535, got {v}")
    return v


def _wind(text: str) -> tuple[float, float, float, float]:
    parts = text.split(",")
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--wind {text!r}: expected N,E,D[,GUST] in m/s") from None
    if len(vals) not in (3, 4) or not all(abs(v) < 100 for v in vals):
        raise argparse.ArgumentTypeError(f"--wind {text!r}: expected N,E,D[,GUST] in m/s")
    if len(vals) == 3:
        vals.append(0.0)
    if vals[3] < 0:
        raise argparse.ArgumentTypeError(f"--wind {text!r}: GUST must be >= 0")
    return (vals[0], vals[1], vals[2], vals[3])


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--model", default="sihsim_quadx", help="vehicle model (sihsim_quadx, x500)")
    p.add_argument("--seed", type=int, default=0, help="random seed (noise, gusts, packet loss)")
    p.add_argument("--wind", type=_wind, default=None, metavar="N,E,D[,GUST]",
                   help="steady wind in m/s NED (the way the air moves) and gust strength")
    p.add_argument("--instance", type=int, default=0, metavar="N",
                   help="offset every default port by N, like PX4 multi-vehicle SITL")
    p.add_argument("--mavlink-port", type=_port, default=None, metavar="PORT",
                   help="onboard link: send to 127.0.0.1:PORT and hear only it (default 14540+N, "
                        "then like PX4 the first local peer that speaks)")
    p.add_argument("--mavlink-bind-port", type=_port, default=None, metavar="PORT",
                   help="onboard link: local port (default 14580+N; 0 = any free port)")
    p.add_argument("--gcs-port", type=_port, default=None, metavar="PORT",
                   help="ground-station link: send to 127.0.0.1:PORT and hear only it (default 14550, "
                        "then like PX4 the first local peer that speaks)")
    p.add_argument("--gcs-bind-port", type=_port, default=None, metavar="PORT",
                   help="ground-station link: local port (default 18570+N; 0 = any free port)")
    p.add_argument("--no-gcs", action="store_true", help="no ground-station link")
    p.add_argument("--control-port", type=_port, default=None, metavar="PORT",
                   help="control channel TCP port on 127.0.0.1 (default 14700+N; 0 = any free port)")
    p.add_argument("--instant", action="store_true",
                   help="skip PX4's start-up delays (heartbeat 1.2 s, position 1.7 s, armable 4.5 s)")
    p.add_argument("--estimator", choices=("px4like", "ekf2", "perfect"), default="px4like",
                   help="px4like: the estimate errs, calmly, like EKF2 on SIH (default); ekf2: as EKF2 on real "
                        "PX4 SITL (SIH) errs, fitted to it (docs/SIM_FIDELITY.md); perfect: estimate = truth")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="set a PX4 parameter at boot (repeatable), e.g. COM_OBL_RC_ACT=0")
    p.add_argument("--rc", action="store_true", help="the virtual transmitter is on from boot")
    p.add_argument("--watch-pid", type=int, default=None, metavar="PID",
                   help="exit when process PID is gone (test harnesses: no orphaned vehicles)")
    p.add_argument("--clock-rate", type=float, default=0.99, metavar="R",
                   help="sim seconds per wall second (PX4 SITL's clock ran at 0.988-0.992 of the host's, and a "
                        "real autopilot's crystal drifts against the companion's: 1.0 hides what that does to a "
                        "loop clocked on the host)")
    p.add_argument("--log-level", default="info", choices=("debug", "info", "warning", "error"))
    p.add_argument("--log-format", default="auto", choices=("auto", "json", "console"))


def _fail(msg: str, code: int = exitcodes.USAGE) -> int:
    print(f"offboardd sim: {msg}", file=sys.stderr)
    return code


def build(args: argparse.Namespace, log: Any) -> tuple[Any, dict[str, int]]:
    """Autopilot with its links (not yet running). Raises ValueError with a clear message."""
    from daemon.sim import link as ml
    from daemon.sim.commander import Boot
    from daemon.sim.models import get_model
    from daemon.sim.params import ParamError, ParamStore, parse_assignment
    from daemon.sim.quad import SimQuad
    from daemon.sim.runner import Autopilot

    if not 0 <= args.instance <= 200:
        raise ValueError(f"--instance must be in 0..200, got {args.instance}")
    model = get_model(args.model)
    assignments = [parse_assignment(a) for a in args.param]
    params = ParamStore()
    model_params = getattr(model, "px4_params", {}) or {}
    for name, value in model_params.items():
        if name in params:
            params.set(name, value)
    wind = None
    if args.wind is not None:
        from daemon.sim.physics import Wind

        wind = Wind(mean_ned=args.wind[:3], gust_m_s=args.wind[3])
    from daemon.sim.estimator import EstimatorConfig

    # --instant: the estimate is valid from the first step too (PX4's 1.7 s otherwise)
    if args.estimator == "perfect":
        estimator = EstimatorConfig.perfect(instant=args.instant)
    elif args.estimator == "ekf2":
        estimator = EstimatorConfig.ekf2_sih(instant=args.instant)
    else:
        estimator = EstimatorConfig(instant=True) if args.instant else None
    quad = SimQuad(model, seed=args.seed, wind=wind, estimator=estimator)
    boot = Boot.instant() if args.instant else Boot()
    ap = Autopilot(quad, params, boot, random.Random(args.seed + 7919), log=log)
    for name, value in assignments:
        try:
            params.set(name, value)
        except ParamError as exc:
            raise ValueError(f"--param {name}={value}: {exc}") from None
    if args.rc:
        ap.rc.connected = True
    n = args.instance
    host = "127.0.0.1"
    target = args.mavlink_port if args.mavlink_port is not None else 14540 + n
    bind = args.mavlink_bind_port if args.mavlink_bind_port is not None else 14580 + n
    rng = random.Random(args.seed + 104729)
    sysid = params.i("MAV_SYS_ID")  # PX4 reads it once at boot
    if not 1 <= sysid <= 250:
        raise ValueError(f"--param MAV_SYS_ID={sysid}: a MAVLink system id is 1..250")
    try:
        onboard = ml.MavlinkLink("onboard", (host, bind), (host, target), ml.ONBOARD_RATES_HZ, rng, sysid=sysid,
                                 fixed_peer=args.mavlink_port is not None)
    except OSError as exc:
        raise ValueError(f"onboard link: cannot bind 127.0.0.1:{bind}: {exc.strerror}") from None
    ap.add_link(onboard)
    info = {"mavlink_bind": onboard.bound[1], "mavlink_target": target}
    if not args.no_gcs:
        gtarget = args.gcs_port if args.gcs_port is not None else 14550
        gbind = args.gcs_bind_port if args.gcs_bind_port is not None else 18570 + n
        try:
            gcs = ml.MavlinkLink("gcs", (host, gbind), (host, gtarget), ml.GCS_RATES_HZ, rng, sysid=sysid,
                                 fixed_peer=args.gcs_port is not None)
        except OSError as exc:
            raise ValueError(f"gcs link: cannot bind 127.0.0.1:{gbind}: {exc.strerror}") from None
        ap.add_link(gcs)
        info.update(gcs_bind=gcs.bound[1], gcs_target=gtarget)
    return ap, info


def main(args: argparse.Namespace) -> int:
    import structlog

    from daemon.logging_setup import setup_logging
    from daemon.sim.control_channel import ControlHandler, ControlServer
    from daemon.sim.runner import LoopStats, run_realtime

    setup_logging(args.log_level, args.log_format, stream=sys.stderr)
    logger = structlog.get_logger("sim")

    def log(event: str, **kw: Any) -> None:
        level = "warning" if event in ("failsafe", "crash", "arm_rejected", "mode_rejected") else "info"
        getattr(logger, level)(event, **kw)

    if not 0.5 <= args.clock_rate <= 2.0:
        return _fail(f"--clock-rate: {args.clock_rate} outside 0.5..2.0")
    try:
        ap, info = build(args, log)
    except ValueError as exc:
        return _fail(str(exc))
    stop = {"flag": False}

    def request_stop(*_: Any) -> None:
        stop["flag"] = True

    signal.signal(signal.SIGTERM, request_stop)
    signal.signal(signal.SIGINT, request_stop)
    sel = selectors.DefaultSelector()
    n = args.instance
    cport = args.control_port if args.control_port is not None else 14700 + n
    stats = LoopStats()
    try:
        server = ControlServer(ControlHandler(ap, request_stop, stats), sel, cport)
    except OSError as exc:
        return _fail(f"control channel: cannot listen on 127.0.0.1:{cport}: {exc.strerror}", exitcodes.UNAVAILABLE)
    info.update(control_port=server.port, pid=os.getpid())

    def ready() -> None:
        print(json.dumps({"sim_ready": info}), flush=True)
        log("sim_started", model=args.model, seed=args.seed, instant=args.instant, **info)

    watch = {"next": 0.0}

    def should_stop() -> bool:
        if args.watch_pid is not None and ap.t_s >= watch["next"]:
            watch["next"] = ap.t_s + 0.5
            try:
                os.kill(args.watch_pid, 0)
            except ProcessLookupError:
                log("watched_process_gone", pid=args.watch_pid)
                return True
            except PermissionError:
                pass
        return stop["flag"]

    try:
        run_realtime(ap, sel, ready, should_stop, stats, speed=args.clock_rate)
    finally:
        server.close()
        for lk in ap.links.values():
            lk.close()
        log("sim_stopped", t_s=round(ap.t_s, 3), steps=stats.steps, slips=stats.slips,
            crashed=bool(getattr(ap.quad.truth, "crashed", False)))
    return exitcodes.OK
