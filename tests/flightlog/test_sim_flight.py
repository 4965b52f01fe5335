"""A flight of the simulated vehicle (SimQuad, in process: no MAVLink) flown by the real
PositionController at 50 Hz, recorded by FlightRecorder: PX4's reader opens the log with the
expected topics and sample counts, replay reproduces every output bit for bit, plot works.

This is the control task's loop without the service around it; the end-to-end test through
``offboardd run`` (MAVSDK, the supervisor) belongs to the service once the recorder is wired.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import pyulog  # test extra: missing it is a failure, not a skip

from daemon.config import load_config
from daemon.control.types import ControlInput, Land, Mode, Takeoff, VehicleState, Waypoints
from daemon.flightlog.reader import load_flight
from daemon.flightlog.recorder import FlightRecorder, TickTiming
from daemon.flightlog.replay import replay, summary
from daemon.sim import quad  # noqa: F401 -- our own module: an import error fails the file


RATE_HZ = 50
STEPS_PER_TICK = 5  # SimQuad steps 4 ms


def _state(e) -> VehicleState:
    pos = np.array(e.pos_ned, dtype=float)  # NaN per invalid axis, as the vehicle boundary does
    if not e.xy_valid:
        pos[:2] = math.nan
    if not e.z_valid:
        pos[2] = math.nan
    return VehicleState(t_s=e.t_s, pos_ned=pos, vel_ned=np.array(e.vel_ned, dtype=float),
                        q_ned_frd=np.array(e.q_ned_frd, dtype=float), yaw_rad=e.yaw_rad, armed=True,
                        xy_reset_counter=e.xy_reset_counter, z_reset_counter=e.z_reset_counter,
                        acc_ned=np.array(e.acc_ned, dtype=float))


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory):
    from daemon.control.controller import PositionController
    from daemon.sim.quad import SimQuad

    params = load_config(None).params("sim")
    quad = SimQuad("sihsim_quadx", seed=3)
    while not (quad.estimate.xy_valid and quad.estimate.z_valid):  # the service engages only then
        quad.step()
    quad.set_armed(True)
    ctrl = PositionController(params)
    d = tmp_path_factory.mktemp("sim")
    sim_clock = [0.0]
    rec = FlightRecorder(d, clock=lambda: sim_clock[0])  # the loop's clock here is the sim's
    rec.start_flight(params, {"profile": "sim", "vehicle": "sihsim_quadx"}, ctrl)
    takeoff, goto, land = Takeoff(3.0), Waypoints(((4.0, 2.0, -3.0, math.nan),), 2.0, 0.3), Land()
    phase, t_phase = takeoff, 0.0
    dt = 1.0 / RATE_HZ
    max_alt = 0.0
    for k in range(40 * RATE_HZ):
        t = k * dt
        sim_clock[0] = t
        state = _state(quad.estimate)
        out = ctrl.update(state, ControlInput(Mode.AUTO, auto=phase), dt)
        rec.record_tick(t, state, ControlInput(Mode.AUTO, auto=phase), dt, out,
                        TickTiming(jitter_s=0.0, state_age_s=quad.truth.t_s - state.t_s), vehicle_mode="OFFBOARD")
        if out.auto_done and t - t_phase > 1.0:
            nxt = {id(takeoff): goto, id(goto): land}.get(id(phase))
            rec.event("supervisor", t, state="auto", task=type(nxt).__name__ if nxt else "done")
            if nxt is None:
                break
            phase, t_phase = nxt, t
        quad.fly_attitude(out.q_ned_frd, min(max(out.thrust, 0.0), 1.0))
        for _ in range(STEPS_PER_TICK):
            quad.step()
        max_alt = max(max_alt, -quad.truth.pos_ned[2])
    rec.end_flight()
    assert rec.close()
    (path,) = d.glob("*.ulg")
    return path, k + 1, max_alt, quad.truth


def test_sim_flight_log_opens_in_pyulog(sim_log):
    path, n, max_alt, truth = sim_log
    assert max_alt > 2.5 and not truth.crashed  # a real flight: took off, flew, came back down
    assert truth.pos_ned[2] > -0.3 and math.hypot(truth.pos_ned[0] - 4.0, truth.pos_ned[1] - 2.0) < 1.0
    u = pyulog.ULog(str(path))
    counts = {d.name: len(d.data["timestamp"]) for d in u.data_list}
    assert counts["vehicle_state"] == counts["control_input"] == counts["control_output"] == counts["loop_timing"] == n
    assert counts["auto_waypoint"] == 1
    assert n > 10 * RATE_HZ  # takeoff + goto + land take well over 10 s
    assert u.initial_parameters["MPC_THR_HOVER"] == pytest.approx(load_config(None).params("sim").hover_thrust, abs=1e-6)
    assert u.last_timestamp - u.start_timestamp == (n - 1) * 20_000  # the duration PX4's tools show
    assert '"class": "daemon.control.controller:PositionController"' in u.msg_info_dict["offboardd_controller_state"]
    assert [m.message for m in u.logged_messages if m.message.startswith("supervisor")] == [
        "supervisor state=auto task=Waypoints", "supervisor state=auto task=Land", "supervisor state=auto task=done"]


def test_sim_flight_replays_bit_exact(sim_log):
    path, n, _, _ = sim_log
    result = replay(load_flight(path))
    assert result.n_compared == n
    assert result.identical, summary(result)
    assert all(d.max_abs == 0.0 for d in result.diffs)


def test_sim_flight_plot(sim_log, tmp_path, monkeypatch):
    import matplotlib  # noqa: F401 -- test extra: missing it fails
    from daemon import cli

    out = tmp_path / "sim.png"
    assert cli.main(["plot", str(sim_log[0]), "-o", str(out)]) == 0
    assert out.read_bytes()[:4] == b"\x89PNG"
