"""The Vehicle boundary without MAVSDK: the snapshot's LOCAL_POSITION_NED stand-in, reboot detection."""

from __future__ import annotations

import numpy as np

from daemon.vehicle import telemetry as tm
from daemon.vehicle.link import LinkConfig, Vehicle


def _odom(t_s: float, x: float, counter: int) -> tm.Odometry:
    return tm.Odometry(t_s=t_s, pos_ned=np.array([x, 0.0, -3.0]), vel_ned=np.zeros(3),
                       q_ned_frd=np.array([1.0, 0.0, 0.0, 0.0]), reset_counter=counter, quality=100)


def test_lpn_standing_in_keeps_odometrys_reset_counter() -> None:
    v = Vehicle(LinkConfig())
    v.odom.put(_odom(10.0, 1.0, 15), t_mono=100.0)
    lpn = tm.decode_local_position_ned({"time_boot_ms": 10700, "x": 1.05, "y": 0.0, "z": -3.0, "vx": 0.0, "vy": 0.0, "vz": 0.0})
    v.lpn.put(lpn, t_mono=100.7)
    snap = v.snapshot(now_mono=100.8)  # ODOMETRY 0.8 s old: LOCAL_POSITION_NED stands in
    assert snap.odom is not None and abs(float(snap.odom.pos_ned[0]) - 1.05) < 1e-9
    # a change of message is not an estimator reset (PX4's counter was 15, LPN has none)
    assert snap.odom.reset_counter == 15
    # fresh ODOMETRY again: its own sample and counter
    v.odom.put(_odom(10.9, 1.1, 15), t_mono=100.9)
    snap = v.snapshot(now_mono=100.95)
    assert snap.odom.reset_counter == 15 and abs(float(snap.odom.pos_ned[0]) - 1.1) < 1e-9


class _Msg:
    def __init__(self, t_s: float, system_id: int = 1, component_id: int = 1, counter: int = 3) -> None:
        import json
        self.message_name = "ODOMETRY"
        self.system_id, self.component_id = system_id, component_id
        self.fields_json = json.dumps({"time_usec": int(t_s * 1e6), "x": 0.0, "y": 0.0, "z": -1.0, "vx": 0.0, "vy": 0.0, "vz": 0.0,
                                       "q": [1.0, 0.0, 0.0, 0.0], "reset_counter": counter, "quality": 100, "child_frame_id": 1})


def test_a_vehicle_clock_going_back_is_a_reboot_and_redoes_the_connect_work() -> None:
    """PX4 SITL restarted inside MAVSDK's 3 s heartbeat timeout: no disconnect is seen, so the
    ODOMETRY clock going back is what tells; the stream rates and the parameter check are redone."""
    import asyncio

    async def go() -> tuple[int, list[str]]:
        v = Vehicle(LinkConfig())
        v._loop = asyncio.get_running_loop()
        v.connected = True
        done: list[str] = []

        async def rates() -> None:
            done.append("rates")
        v._request_rates = rates  # type: ignore[method-assign]
        v.on_connection_change = lambda c: done.append(f"connection_change {c}")
        for t in (100.0, 100.02, 100.04):
            v._on_odometry(_Msg(t), None)
        v._on_odometry(_Msg(100.03), None)  # a reordered old datagram: not a reboot
        await asyncio.sleep(0.05)
        assert v.reboots == 0 and not done
        v._on_odometry(_Msg(2.5), None)  # the new PX4's boot clock
        await asyncio.sleep(0.05)
        return v.reboots, done

    reboots, done = asyncio.run(go())
    assert reboots == 1
    assert sorted(done) == ["connection_change True", "rates"]


class _Heartbeat:
    def __init__(self, armed: bool, system_id: int = 1, component_id: int = 1) -> None:
        import json
        self.message_name = "HEARTBEAT"
        self.system_id, self.component_id = system_id, component_id
        self.fields_json = json.dumps({"type": 2, "autopilot": 12, "base_mode": 128 | 1 if armed else 1,
                                       "custom_mode": 0x4030000, "system_status": 4})


def test_only_our_autopilot_is_heard_not_another_system_on_the_link() -> None:
    """A second vehicle (or PX4 forwarding what its ground-station link hears) on our link: its
    ODOMETRY and HEARTBEAT are not ours. In a CI run a simulator's stream, forwarded by PX4,
    interleaved its clock and its 'disarmed' with our PX4's, and the daemon released a flying
    vehicle; here, a system 2 beside our system 1 changes nothing."""
    import asyncio

    async def go() -> Vehicle:
        v = Vehicle(LinkConfig())
        v._loop = asyncio.get_running_loop()
        v._sysid = 1
        v._on_heartbeat(_Heartbeat(True), None)
        for t in (30.0, 30.02, 30.04):
            v._on_odometry(_Msg(t, counter=16), None)
        v._on_heartbeat(_Heartbeat(False, system_id=2), None)
        v._on_odometry(_Msg(0.5, system_id=2, counter=0), None)
        v._on_odometry(_Msg(30.06, component_id=197, counter=0), None)  # another component of ours
        await asyncio.sleep(0.05)
        return v

    v = asyncio.run(go())
    od, _ = v.odom.get()
    assert od is not None and abs(od.t_s - 30.04) < 1e-9 and od.reset_counter == 16
    assert v.heartbeat.get()[0][0] is True  # still armed: system 2's heartbeat was not ours
    assert v.reboots == 0 and v.foreign_messages == 3


def test_two_autopilots_with_our_system_id_are_told_from_a_reboot() -> None:
    """Two clocks that interleave (a second PX4 with our system id on the link) are a conflict;
    a reboot (the clock goes back and runs on, even across a gap) is not."""
    import asyncio

    async def go(samples: list[float]) -> Vehicle:
        v = Vehicle(LinkConfig())
        v._loop = asyncio.get_running_loop()

        async def rates() -> None:
            pass
        v._request_rates = rates  # type: ignore[method-assign]
        for t in samples:
            v._on_odometry(_Msg(t), None)
        await asyncio.sleep(0.05)
        return v

    a = [30.0, 30.02, 30.04]
    v = asyncio.run(go(a + [0.5, 30.06, 0.52, 30.08]))
    assert v.clock_conflicts == 2 and v.snapshot().vehicle_conflict
    v = asyncio.run(go(a + [0.5, 0.52, 0.54, 4.0, 4.02]))  # a reboot, then a 3.5 s gap in its stream
    assert v.clock_conflicts == 0 and not v.snapshot().vehicle_conflict and v.reboots == 1
