"""How a landing ends: touchdown to disarm, PX4's own AUTO.LAND against the daemon's land.

    .venv/bin/python bench/landing_end.py --vehicle sim --runs 3
    .venv/bin/python bench/landing_end.py --vehicle px4 --runs 2     # needs real PX4 SITL

One daemon (``offboardd run``, a subprocess) per vehicle; per run two flights from the ground,
each a take-off to 3 m with ``offboardd ctl takeoff 3`` and a 3 s hover, then:
  px4        ``ctl release`` (PX4's Hold), then ``ctl land``: not engaged, so the daemon hands
             the landing to PX4 (action.land: AUTO.LAND, PX4's land detector, PX4's disarm)
  offboardd  ``ctl land`` while engaged: the daemon's own land task to the end
Judged by ground truth (the sim's truth, or PX4 SIH's HIL_STATE_QUATERNION): touchdown is the
first sample at ground level (within GROUND_TOL_M of where the vehicle stood before take-off)
with vertical speed below TOUCH_VZ_M_S that the vehicle does not leave again; disarm is the
first truth sample that shows the vehicle disarmed. Prints per-flight figures and the medians
side by side, with the load average.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any, Callable

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from daemon import ctl  # noqa: E402

GROUND_TOL_M = 0.1
TOUCH_VZ_M_S = 0.15
CONFIG = "control:\n  rate_hz: 50\n  profile: {profile}\nlog:\n  level: info\n  format: json\n"


class Truth:
    """Samples (t_s sim time, d, vd, armed) from either vehicle, recorded in a thread."""

    def __init__(self, sample: Callable[[], tuple[float, float, float, bool]], period_s: float) -> None:
        self.sample = sample
        self.period_s = period_s
        self.rows: list[tuple[float, float, float, bool]] = []
        self.recording = False
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            if self.recording:
                try:
                    self.rows.append(self.sample())
                except Exception:  # noqa: BLE001 -- a missed sample only lowers the resolution
                    pass
            time.sleep(self.period_s)

    def now(self) -> tuple[float, float, float, bool]:
        return self.sample()

    def close(self) -> None:
        self._stop.set()
        self._t.join(2)


def touchdown_to_disarm(rows: list[tuple[float, float, float, bool]], ground_d: float) -> tuple[float, float]:
    """(touchdown sim time, disarm - touchdown) from recorded truth."""
    disarm_i = next(i for i, r in enumerate(rows) if not r[3])
    td_i = None
    for i in range(disarm_i, -1, -1):  # walk back from the disarm while the vehicle sits on the ground
        t, d, vd, _ = rows[i]
        if d >= ground_d - GROUND_TOL_M and abs(vd) < TOUCH_VZ_M_S:
            td_i = i
        else:
            break
    if td_i is None:
        raise RuntimeError("disarmed before touching down (or not on the ground at the disarm)")
    return rows[td_i][0], rows[disarm_i][0] - rows[td_i][0]


def run_ctl(sock: str, *argv: str) -> tuple[int, str]:
    r = subprocess.run([sys.executable, "-m", "daemon", "ctl", "--socket", sock, *argv], capture_output=True, text=True, timeout=300)
    return r.returncode, (r.stdout + r.stderr).strip()


def fly(sock: str, truth: Truth, who: str) -> dict[str, Any]:
    t, ground_d, _, armed = truth.now()
    assert not armed, "armed before the flight"
    for attempt in range(3):  # a loaded host can miss the engage's heartbeat window: say so, retry
        code, out = run_ctl(sock, "takeoff", "3")
        if code == 0:
            break
        print(json.dumps({"who": who, "takeoff_failed": out}), flush=True)
        time.sleep(5.0)
    assert code == 0, out
    # settle at the target: wait (on the vehicle's clock) for a still hover
    t0 = truth.now()[0]
    while True:
        t, d, vd, _ = truth.now()
        if ground_d - d > 2.5 and abs(vd) < 0.1 and t - t0 > 6.0:
            break
        assert t - t0 < 60, "take-off did not settle"
        time.sleep(0.1)
    if who == "px4":
        code, out = run_ctl(sock, "release")
        assert code == 0, out
    truth.rows = []
    truth.recording = True
    code, out = run_ctl(sock, "land", "--timeout", "180")
    time.sleep(0.5)
    truth.recording = False
    assert code == 0, out
    t_td, dt = touchdown_to_disarm(truth.rows, ground_d)
    return {"who": who, "touchdown_to_disarm_s": round(dt, 2), "land_cmd_to_disarm_s": round(next(r[0] for r in truth.rows if not r[3]) - truth.rows[0][0], 2), "ctl": out}


def start_vehicle(kind: str) -> tuple[Any, str, Truth, str]:
    if kind == "sim":
        from daemon.sim.testing import start_sim

        sim = start_sim()

        def sample() -> tuple[float, float, float, bool]:
            tr = sim.control.truth()
            return tr["t_s"], tr["pos_ned"][2], tr["vel_ned"][2], bool(tr["armed"])

        return sim, sim.mavlink_url, Truth(sample, 0.05), "sim"
    from daemon.px4sitl.launcher import start_px4

    px4 = start_px4(params={"COM_OBL_RC_ACT": 5})

    def sample_px4() -> tuple[float, float, float, bool]:
        tr = px4.truth.latest()
        assert tr is not None
        return tr.t_s, tr.pos_ned[2], tr.vel_ned[2], tr.armed

    px4.truth.set_reference()
    return px4, px4.mavsdk_url, Truth(sample_px4, 0.01), "sitl_sih_quadx"


def main() -> int:
    import signal

    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # stop the vehicle and the daemon on the way out
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--vehicle", choices=("sim", "px4"), default="sim")
    ap.add_argument("--runs", type=int, default=3)
    args = ap.parse_args()
    veh, url, truth, profile = start_vehicle(args.vehicle)
    tmp = tempfile.mkdtemp(prefix="offboardd-bench-land-")
    cfg = os.path.join(tmp, "offboardd.yaml")
    Path(cfg).write_text(CONFIG.format(profile=profile))
    sock = os.path.join(tmp, "d.sock")
    log = open(os.path.join(tmp, "daemon.log"), "wb")
    d = subprocess.Popen([sys.executable, "-m", "daemon", "run", "--config", cfg, "--connect", url, "--socket", sock],
                         stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True)
    results: list[dict[str, Any]] = []
    ok = False
    try:
        end = time.monotonic() + 60
        while True:  # connected and armable
            try:
                st = ctl.request(sock, {"cmd": "status"})["state"]
                if st["state"] == "standby" and st["flight_mode"] != "UNKNOWN" and st["position_ned"]:
                    break
            except (ctl.DaemonUnreachable, KeyError, TypeError):
                pass
            assert time.monotonic() < end, "daemon not ready"
            time.sleep(0.2)
        time.sleep(6.0 if args.vehicle == "px4" else 5.0)  # past the vehicle's armable time
        for run in range(args.runs):
            for who in ("px4", "offboardd"):
                r = fly(sock, truth, who)
                r["run"] = run
                results.append(r)
                print(json.dumps(r), flush=True)
                time.sleep(3.0)  # PX4 refuses a re-arm right after a disarm for a moment
        ok = True
    finally:
        d.terminate()
        try:
            d.wait(10)
        except subprocess.TimeoutExpired:
            d.kill()
        truth.close()
        veh.close()
        log.close()
        if ok:
            shutil.rmtree(tmp, ignore_errors=True)
        else:  # the daemon's log is what tells why
            print(f"landing_end: failed; the daemon's config and log are kept in {tmp}", file=sys.stderr)
    load = os.getloadavg()
    print(f"\nvehicle {args.vehicle}, {args.runs} runs, load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    print(f"{'who':<10} {'touchdown->disarm median (s)':>30} {'all':>30} {'land cmd->disarm median (s)':>30}")
    for who in ("px4", "offboardd"):
        rs = [r for r in results if r["who"] == who]
        td = [r["touchdown_to_disarm_s"] for r in rs]
        lc = [r["land_cmd_to_disarm_s"] for r in rs]
        print(f"{who:<10} {statistics.median(td):>30.2f} {str(td):>30} {statistics.median(lc):>30.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
