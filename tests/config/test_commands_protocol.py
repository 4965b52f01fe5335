"""daemon.commands: request parsing (the socket's only door) and reply encoding."""

from __future__ import annotations

import dataclasses
import enum
import json
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from daemon import commands as K
from daemon.commands import RequestError, parse_request
from daemon.config import GeofenceConfig, LimitsConfig
from tests import protocol_spec as spec

LIM = LimitsConfig()


def req(**kw) -> str:
    return json.dumps(kw)


# --- good requests ---------------------------------------------------------------------------


GOOD = [
    ({"cmd": "status"}, K.Status()),
    ({"cmd": "engage", "mode": "posctl"}, K.Engage("POSCTL")),
    ({"cmd": "engage", "mode": "OFFBOARD"}, K.Engage("OFFBOARD")),
    ({"cmd": "takeoff"}, K.Takeoff(None)),
    ({"cmd": "takeoff", "alt_m": 3}, K.Takeoff(3.0)),
    ({"cmd": "goto", "n": 1, "e": 2.5, "d": -3}, K.Goto(1.0, 2.5, -3.0, None)),
    ({"cmd": "goto", "n": 1, "e": 2, "d": -3, "yaw_rad": 0.5}, K.Goto(1.0, 2.0, -3.0, 0.5)),
    ({"cmd": "goto", "n": 1, "e": 2, "d": -3, "yaw_deg": 90}, K.Goto(1.0, 2.0, -3.0, math.pi / 2)),
    ({"cmd": "goto", "n": 1, "e": 2, "d": -3, "yaw_deg": 270}, K.Goto(1.0, 2.0, -3.0, -math.pi / 2)),  # wrapped
    ({"cmd": "goto", "n": 1, "e": 2, "d": -3, "yaw_rad": None}, K.Goto(1.0, 2.0, -3.0, None)),
    ({"cmd": "velocity", "vn": 1, "ve": -1, "vd": 0.5}, K.Velocity(1.0, -1.0, 0.5, None, None)),
    ({"cmd": "velocity", "vn": 0, "ve": 0, "vd": 0, "yaw_rate_deg_s": 30, "ttl_s": 2},
     K.Velocity(0.0, 0.0, 0.0, math.radians(30), 2.0)),
    ({"cmd": "hold"}, K.Hold()),
    ({"cmd": "land"}, K.Land()),
    ({"cmd": "release"}, K.Release()),
    ({"cmd": "profile", "name": "sitl_x500"}, K.Profile("sitl_x500")),
    ({"cmd": "sticks", "roll": -1, "pitch": 1, "yaw": 0, "throttle": 0.5}, K.SticksCmd(-1.0, 1.0, 0.0, 0.5)),
    ({"cmd": "follow", "n": 1, "e": 2, "d": -3, "vn": 1, "ve": 0, "vd": 0},
     K.FollowCmd(1.0, 2.0, -3.0, 1.0, 0.0, 0.0, (0.0, 0.0, 0.0))),
    ({"cmd": "follow", "n": 1, "e": 2, "d": -3, "vn": 1, "ve": 0, "vd": 0, "offset": [0, -2, -1]},
     K.FollowCmd(1.0, 2.0, -3.0, 1.0, 0.0, 0.0, (0.0, -2.0, -1.0))),
    ({"cmd": "follow", "n": 1, "e": 2, "d": -3, "vn": 1, "ve": 0, "vd": 0, "an": -0.5, "ae": 1.5, "ad": 0},
     K.FollowCmd(1.0, 2.0, -3.0, 1.0, 0.0, 0.0, (0.0, 0.0, 0.0), (-0.5, 1.5, 0.0))),
]


@pytest.mark.parametrize("request_,expected", GOOD, ids=[json.dumps(r) for r, _ in GOOD])
def test_good_request_parses(request_, expected):
    got = parse_request(json.dumps(request_), LIM)
    assert got == expected
    assert parse_request(json.dumps(request_).encode() + b"\n", LIM) == expected  # bytes with newline


def test_waypoints_parse_with_keep_heading_as_nan():
    cmd = parse_request(req(cmd="waypoints", points=[[0, 0, -2], [5, 0, -2, None], [5, 5, -2, 1.0]],
                            cruise_speed_m_s=2, acceptance_radius_m=0.3), LIM)
    assert isinstance(cmd, K.WaypointsCmd)
    assert cmd.cruise_speed_m_s == 2.0 and cmd.acceptance_radius_m == 0.3
    assert [p[:3] for p in cmd.points] == [(0.0, 0.0, -2.0), (5.0, 0.0, -2.0), (5.0, 5.0, -2.0)]
    assert math.isnan(cmd.points[0][3]) and math.isnan(cmd.points[1][3]) and cmd.points[2][3] == 1.0


# --- bad requests: the error names what is wrong ----------------------------------------------

BAD = [
    ("", "empty request"),
    ("   \n", "empty request"),
    ("{", "malformed JSON"),
    ("{\"cmd\": \"status\",}", "malformed JSON"),
    ("[1, 2]", "must be a JSON object"),
    ("\"status\"", "must be a JSON object"),
    ("{}", "missing field 'cmd'"),
    (req(cmd=3), "field 'cmd' must be a string"),
    ('{"cmd": "goto", "n": 1, "e": 2, "d": -3, "cmd": "land"}', "duplicate field 'cmd'"),
    ('{"cmd": "goto", "n": 1, "e": 2, "d": -3, "n": 100}', "duplicate field 'n'"),
    ('{"cmd": "status"} {"cmd": "land"}', "malformed JSON"),
    (req(cmd="fly"), "unknown command 'fly'"),
    (req(cmd="folow"), "did you mean 'follow'"),
    (req(cmd="status", x=1), "status: unknown field 'x'"),
    (req(cmd="goto", n=1, e=2, d=-3, yw=1), "goto: unknown field 'yw'"),
    (req(cmd="goto", n=1, e=2), "goto: missing field 'd'"),
    (req(cmd="goto", n=1, e="2", d=-3), "goto: e: must be a number, got a string"),
    (req(cmd="goto", n=True, e=2, d=-3), "goto: n: must be a number, got a boolean"),
    (req(cmd="goto", n=None, e=2, d=-3), "goto: missing field 'n'"),
    ('{"cmd": "goto", "n": NaN, "e": 0, "d": -3}', "non-finite number NaN"),
    ('{"cmd": "goto", "n": Infinity, "e": 0, "d": -3}', "non-finite number Infinity"),
    ('{"cmd": "goto", "n": -Infinity, "e": 0, "d": -3}', "non-finite number -Infinity"),
    ('{"cmd": "goto", "n": 1e999, "e": 0, "d": -3}', "goto: n: must be finite"),
    ('{"cmd": "goto", "n": 1' + "0" * 5000 + ', "e": 0, "d": -3}', "malformed JSON"),
    (req(cmd="goto", n=1, e=2, d=3), "goto: d: altitude -3 m (d = 3) is outside limits"),
    (req(cmd="goto", n=1, e=2, d=-500), "goto: d: altitude 500 m"),
    (req(cmd="goto", n=1000, e=0, d=-3), "goto: n/e: target 1000.0 m from the origin exceeds limits.max_distance_m"),
    (req(cmd="goto", n=1, e=2, d=-3, yaw_rad=1, yaw_deg=1), "goto: give yaw_rad or yaw_deg, not both"),
    (req(cmd="goto", n=1, e=2, d=-3, yaw_deg="north"), "goto: yaw_deg: must be a number"),
    (req(cmd="takeoff", alt_m=0.2), "takeoff: alt_m: 0.2 is out of the configured limits [1, 50] m"),
    (req(cmd="takeoff", alt_m=500), "takeoff: alt_m: 500 is out of the configured limits"),
    (req(cmd="takeoff", alt_m=[3]), "takeoff: alt_m: must be a number, got an array"),
    (req(cmd="velocity", vn=20, ve=0, vd=0), "velocity: vn/ve: horizontal speed 20.00 m/s exceeds limits.max_speed_m_s"),
    (req(cmd="velocity", vn=8, ve=8, vd=0), "horizontal speed 11.31 m/s exceeds"),
    (req(cmd="velocity", vn=0, ve=0, vd=5), "velocity: vd: 5 is out of the configured limits [-3, 3] m/s"),
    (req(cmd="velocity", vn=0, ve=0, vd=0, ttl_s=0), "velocity: ttl_s: 0 s must be in (0, 10]"),
    (req(cmd="velocity", vn=0, ve=0, vd=0, ttl_s=100), "velocity: ttl_s: 100 s must be in (0, 10]"),
    (req(cmd="velocity", vn=0, ve=0, vd=0, yaw_rate_deg_s=1000), "velocity: yaw_rate: 1000 deg/s exceeds"),
    (req(cmd="velocity", vn=0, ve=0), "velocity: missing field 'vd'"),
    (req(cmd="engage"), "engage: missing field 'mode'"),
    (req(cmd="engage", mode="STABILIZED"), "engage: mode: unknown mode 'STABILIZED'"),
    (req(cmd="engage", mode=2), "engage: mode: must be a string"),
    (req(cmd="profile"), "profile: missing field 'name'"),
    (req(cmd="profile", name="../etc/passwd"), "profile: name: a profile name is"),
    (req(cmd="profile", name=7), "profile: name: must be a string"),
    (req(cmd="sticks", roll=0, pitch=0, yaw=0), "sticks: missing field 'throttle'"),
    (req(cmd="sticks", roll=1.5, pitch=0, yaw=0, throttle=0.5), "sticks: roll: 1.5 is out of [-1, 1]"),
    (req(cmd="sticks", roll=0, pitch=0, yaw=0, throttle=-0.1), "sticks: throttle: -0.1 is out of [0, 1]"),
    (req(cmd="waypoints"), "waypoints: missing field 'points'"),
    (req(cmd="waypoints", points=[]), "waypoints: points: must not be empty"),
    (req(cmd="waypoints", points={"a": 1}), "waypoints: points: must be an array"),
    (req(cmd="waypoints", points=[[0, 0]]), "waypoints: points[0]: must be [n, e, d]"),
    (req(cmd="waypoints", points=[[0, 0, -2], [0, None, -2]]), "waypoints: points[1][1]: must be a number, got null"),
    (req(cmd="waypoints", points=[[0, 0, -2], [0, 0, 2]]), "waypoints: points[1].d: altitude"),
    (req(cmd="waypoints", points=[[0, 0, -2, "x"]]), "waypoints: points[0][3]: must be a number"),
    (req(cmd="waypoints", points=[[0, 0, -2]] * 1001), "1001 points exceed limits.max_waypoints 1000"),
    (req(cmd="waypoints", points=[[0, 0, -2]], cruise_speed_m_s=0), "waypoints: cruise_speed_m_s: 0 m/s must be in"),
    (req(cmd="waypoints", points=[[0, 0, -2]], acceptance_radius_m=100), "waypoints: acceptance_radius_m: 100 is out"),
    (req(cmd="follow", n=0, e=0, d=-3, vn=0, ve=0), "follow: missing field 'vd'"),
    (req(cmd="follow", n=0, e=0, d=-3, vn=30, ve=0, vd=0), "follow: vn/ve: target speed 30.00 m/s exceeds"),
    (req(cmd="follow", n=0, e=0, d=-3, vn=0, ve=0, vd=0, offset=[0, 0]), "follow: offset: must be [n, e, d]"),
    (req(cmd="follow", n=0, e=0, d=-3, vn=0, ve=0, vd=0, an=1.0), "follow: an/ae/ad: give all three"),
    (req(cmd="follow", n=0, e=0, d=-3, vn=0, ve=0, vd=0, an=4.0, ae=4.0, ad=0.0), "follow: an/ae/ad: target acceleration 5.66 m/s^2 exceeds limits.max_acceleration_m_s2 5"),
    (req(cmd="follow", n=0, e=0, d=-3, vn=0, ve=0, vd=0, an="x", ae=0, ad=0), "follow: an"),
    (req(cmd="follow", n=0, e=0, d=-3, vn=0, ve=0, vd=0, offset=[0, 0, 3]), "follow: d: altitude 0 m"),
]


@pytest.mark.parametrize("line,message", BAD, ids=[m for _, m in BAD])
def test_bad_request_is_rejected_naming_the_problem(line, message):
    with pytest.raises(RequestError) as info:
        parse_request(line, LIM)
    assert message in str(info.value)


def test_other_buffer_types():
    assert parse_request(bytearray(b'{"cmd": "hold"}'), LIM) == K.Hold()
    assert parse_request(memoryview(b'{"cmd": "land"}'), LIM) == K.Land()
    with pytest.raises(RequestError, match="must be text"):
        parse_request(42, LIM)  # type: ignore[arg-type]


def test_non_utf8_and_huge_lines():
    with pytest.raises(RequestError, match="not UTF-8"):
        parse_request(b'{"cmd": "status\xff"}', LIM)
    small = LimitsConfig(max_request_bytes=1024)
    with pytest.raises(RequestError, match="longer than 1024 bytes"):
        parse_request(b'{"cmd": "status", "pad": "' + b"x" * 2000 + b'"}', small)
    with pytest.raises(RequestError, match="longer than 1024 bytes"):
        parse_request('{"cmd": "status", "pad": "' + "é" * 600 + '"}', small)  # counted in bytes
    with pytest.raises(RequestError, match="nested too deeply"):
        parse_request("[" * 200_000 + "]" * 200_000, LIM)


def test_limits_come_from_the_config():
    tight = LimitsConfig(max_speed_m_s=1.0, max_takeoff_alt_m=5.0)
    assert parse_request(req(cmd="velocity", vn=2, ve=0, vd=0), LIM).vn == 2.0
    with pytest.raises(RequestError, match="exceeds limits.max_speed_m_s 1"):
        parse_request(req(cmd="velocity", vn=2, ve=0, vd=0), tight)
    with pytest.raises(RequestError, match=r"\[1, 5\]"):
        parse_request(req(cmd="takeoff", alt_m=10), tight)
    assert parse_request(req(cmd="takeoff", alt_m=10)).alt_m == 10.0  # None -> default limits


def test_known_profiles_and_geofence_are_checked_when_given():
    with pytest.raises(RequestError, match="unknown profile 'x500' .*known: sim, sitl_x500"):
        parse_request(req(cmd="profile", name="x500"), LIM, profiles={"sim", "sitl_x500"})
    assert parse_request(req(cmd="profile", name="sim"), LIM, profiles={"sim"}) == K.Profile("sim")
    fence = GeofenceConfig(north_m=(-10.0, 10.0), east_m=(-10.0, 10.0), down_m=(-20.0, 1.0))
    with pytest.raises(RequestError, match=r"goto: n: 50 m is outside the geofence \[-10, 10\] m"):
        parse_request(req(cmd="goto", n=50, e=0, d=-3), LIM, geofence=fence)
    with pytest.raises(RequestError, match=r"points\[1\].e: -11 m is outside the geofence"):
        parse_request(req(cmd="waypoints", points=[[0, 0, -2], [0, -11, -2]]), LIM, geofence=fence)
    off = dataclasses.replace(fence, enabled=False)
    assert parse_request(req(cmd="goto", n=50, e=0, d=-3), LIM, geofence=off).n == 50.0


# --- fuzz: nothing but RequestError, and bad requests never produce a Command -----------------

json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False, allow_infinity=False) | st.text(max_size=8),
    lambda children: st.lists(children, max_size=5) | st.dictionaries(st.text(max_size=8), children, max_size=5),
    max_leaves=20,
)
field_names = st.sampled_from(sorted({f for _, fs in K.COMMANDS.values() for f in fs} | {"cmd", "x"}))
requests = st.fixed_dictionaries({"cmd": st.sampled_from(list(K.COMMANDS) + ["nope", ""])}) | st.dictionaries(
    field_names, json_values, max_size=6)
near_valid = st.builds(
    lambda cmd, args: {"cmd": cmd, **args},
    st.sampled_from(list(K.COMMANDS)),
    st.dictionaries(field_names.filter(lambda f: f != "cmd"),
                    st.none() | st.booleans() | st.integers(-10**6, 10**6) | st.floats() | st.text(max_size=4)
                    | st.lists(st.lists(st.floats(-50, 50) | st.none(), max_size=5), max_size=4),
                    max_size=7),
)


def _check_parse(line: str | bytes) -> None:
    try:
        cmd = parse_request(line, LIM)
    except RequestError:
        return
    # accepted: it must be a Command whose numbers are all finite and inside the limits
    assert type(cmd) in {c for c, _ in K.COMMANDS.values()}
    for f in dataclasses.fields(cmd):
        v = getattr(cmd, f.name)
        for x in (v if isinstance(v, tuple) else (v,)):
            for y in (x if isinstance(x, tuple) else (x,)):
                if isinstance(y, float) and not (f.name == "points" and math.isnan(y)):
                    assert math.isfinite(y), (f.name, cmd)
    assert repr(parse_request(K.encode_request(cmd), LIM)) == repr(cmd)  # repr: NaN yaw compares equal


@settings(max_examples=400, suppress_health_check=[HealthCheck.too_slow], deadline=None)
@given(st.binary(max_size=200))
def test_fuzz_bytes_only_request_error(data):
    _check_parse(data)


@settings(max_examples=400, suppress_health_check=[HealthCheck.too_slow], deadline=None)
@given(st.text(max_size=200))
def test_fuzz_text_only_request_error(text):
    _check_parse(text)


@settings(max_examples=600, suppress_health_check=[HealthCheck.too_slow], deadline=None)
@given(requests | near_valid)
def test_fuzz_json_objects_only_request_error(obj):
    _check_parse(json.dumps(obj))


# --- properties against an independent description of the protocol (tests/protocol_spec.py) ----
# The generators reach the checks: every request is valid, or valid except for exactly one fault,
# for every command (the old fuzz above rejects almost everything early, for a missing field).

@settings(max_examples=500, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(spec.valid_requests(LIM))
def test_valid_request_of_every_command_is_accepted_carrying_exactly_its_values(case):
    line = json.dumps(case.obj)
    got = parse_request(line, LIM)  # a RequestError here is the failure
    assert spec.same_command(got, case.cmd), (line, got, case.cmd)
    assert isinstance(spec.judge(line, LIM), spec.Valid)  # the description agrees with itself


@settings(max_examples=1000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(spec.one_fault_requests(LIM))
def test_one_fault_is_rejected_naming_that_field(fault):
    """Exactly one fault (non-finite, out of its limit, wrong type, missing, unknown field) in
    an otherwise valid request of every command with arguments: rejected, naming the field."""
    with pytest.raises(RequestError) as info:
        cmd = parse_request(fault.line, LIM)
        pytest.fail(f"{fault.kind} in {fault.field} accepted: {fault.line[:300]} -> {cmd}")
    msg = str(info.value)
    assert msg.startswith(f"{fault.command}: ") and fault.field in msg, (fault, msg)
    assert isinstance(spec.judge(fault.line, LIM), spec.Invalid), fault  # the description rejects it too


def test_one_fault_generator_covers_every_command_and_kind():
    """The generator above reaches every (command, kind) it should: a generator that quietly
    stopped producing, say, out-of-limit numbers for waypoints would make the property vacuous."""
    seen: set[tuple[str, str]] = set()

    @settings(max_examples=1500, deadline=None, database=None, suppress_health_check=list(HealthCheck))
    @given(spec.one_fault_requests(LIM))
    def collect(fault):
        seen.add((fault.command, fault.kind))

    collect()
    numeric = {"takeoff", "goto", "velocity", "sticks", "waypoints", "follow"}
    want = {(c, k) for c in numeric for k in ("non_finite", "out_of_limit", "wrong_type", "unknown_field")}
    want |= {(c, k) for c in ("engage", "profile") for k in ("wrong_value", "missing", "unknown_field")}
    want |= {(c, "missing") for c in numeric - {"takeoff"}}
    assert want <= seen, sorted(want - seen)


ROUND_TRIP = st.one_of(
    st.builds(K.Goto, st.floats(-100, 100), st.floats(-100, 100), st.floats(-100, -1),
              st.none() | st.floats(-3.1, 3.1)),
    st.builds(K.Velocity, st.floats(-5, 5), st.floats(-5, 5), st.floats(-2, 2),
              st.none() | st.floats(-1, 1), st.none() | st.floats(0.1, 10)),
    st.builds(K.SticksCmd, st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1), st.floats(0, 1)),
    st.builds(K.Takeoff, st.none() | st.floats(1, 50)),
    st.builds(K.Engage, st.sampled_from(["MANUAL", "ALTCTL", "POSCTL", "OFFBOARD", "AUTO"])),
    st.builds(K.FollowCmd, st.floats(-100, 100), st.floats(-100, 100), st.floats(-100, -5),
              st.floats(-5, 5), st.floats(-5, 5), st.floats(-2, 2),
              st.tuples(st.floats(-2, 2), st.floats(-2, 2), st.floats(-2, 2))),
    st.just(K.Status()), st.just(K.Hold()), st.just(K.Land()), st.just(K.Release()),
)


@settings(max_examples=300, deadline=None)
@given(ROUND_TRIP)
def test_encode_request_round_trips(cmd):
    assert parse_request(K.encode_request(cmd), LIM) == cmd


def test_waypoints_round_trip_keeps_nan_yaw():
    cmd = K.WaypointsCmd(((0.0, 0.0, -2.0, math.nan), (1.0, 2.0, -3.0, 0.5)), 2.0, None)
    back = parse_request(K.encode_request(cmd), LIM)
    assert back.points[1] == cmd.points[1] and math.isnan(back.points[0][3])
    assert back.cruise_speed_m_s == 2.0 and back.acceptance_radius_m is None


# --- replies ---------------------------------------------------------------------------------


class _Mode(enum.Enum):
    POSCTL = 3


@dataclasses.dataclass(frozen=True)
class _Fs:
    reason: str
    value: float


def test_encode_ok_is_strict_json_from_numpy_nan_enum_dataclass():
    state = {"pos_ned": np.array([1.0, np.nan, -2.0]), "mode": _Mode.POSCTL, "armed": np.bool_(True),
             "rate_hz": np.float64(50.0), "count": np.int64(3), "last_failsafe": _Fs("position_stale", math.inf),
             "setpoint": (1.0, 2.0)}
    line = K.encode_ok(state)
    assert line.endswith(b"\n") and line.count(b"\n") == 1
    rep = json.loads(line, parse_constant=lambda c: pytest.fail(f"non-strict JSON {c}"))
    assert rep == {"ok": True, "state": {"pos_ned": [1.0, None, -2.0], "mode": "POSCTL", "armed": True,
                                         "rate_hz": 50.0, "count": 3,
                                         "last_failsafe": {"reason": "position_stale", "value": None},
                                         "setpoint": [1.0, 2.0]}}
    assert K.decode_reply(line)["state"]["mode"] == "POSCTL"


def test_encode_error_and_decode_reply():
    line = K.encode_error(RequestError("goto: d: bad\nsecond line"))
    assert line.count(b"\n") == 1  # the newline inside is escaped: still one line
    rep = K.decode_reply(line)
    assert rep == {"ok": False, "error": "goto: d: bad\nsecond line"}
    for bad in (b"nope", b"[1]", b'{"ok": 1}', b'{"ok": false}'):
        with pytest.raises(ValueError, match="malformed reply"):
            K.decode_reply(bad)


def test_check_against_position():
    lim = LimitsConfig(max_goto_distance_m=10.0)
    here = np.array([100.0, 0.0, -5.0])
    K.check_against_position(K.Goto(105.0, 0.0, -5.0, None), here, lim)  # 5 m away: fine
    with pytest.raises(RequestError, match=r"goto: target is 20.0 m from the vehicle, beyond limits.max_goto_distance_m 10"):
        K.check_against_position(K.Goto(120.0, 0.0, -5.0, None), here, lim)
    wps = K.WaypointsCmd(((101.0, 0.0, -5.0, math.nan), (100.0, 30.0, -5.0, math.nan)))
    with pytest.raises(RequestError, match=r"waypoints: points\[1\]: target is 30.0 m"):
        K.check_against_position(wps, here, lim)
    follow = K.FollowCmd(100.0, 0.0, -5.0, 0.0, 0.0, 0.0, (0.0, 15.0, 0.0))  # the offset counts
    with pytest.raises(RequestError, match="follow: target is 15.0 m"):
        K.check_against_position(follow, here, lim)
    with pytest.raises(RequestError, match="position is not valid"):
        K.check_against_position(K.Goto(0.0, 0.0, -5.0, None), np.array([np.nan, 0.0, 0.0]), lim)
    K.check_against_position(K.Hold(), np.array([np.nan] * 3), lim)  # not a position target
