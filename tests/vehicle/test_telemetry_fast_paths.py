"""The per-sample / per-tick fast paths of the vehicle boundary give what the plain versions gave:
decode_odometry and unit_quaternion against the previous implementations (kept here as the
reference) over many random and malformed inputs; make_snapshot against Snapshot(...)."""

from __future__ import annotations

import dataclasses
import math
import random
from typing import Any

import numpy as np
import pytest

from daemon.vehicle import telemetry as tm


def ref_unit_quaternion(q: Any) -> np.ndarray | None:
    if q is None:
        return None
    try:
        c = [float(x) for x in (q.tolist() if isinstance(q, np.ndarray) else q)]
    except (TypeError, ValueError):
        return None
    if len(c) != 4 or not all(math.isfinite(x) for x in c):
        return None
    n = math.sqrt(c[0] * c[0] + c[1] * c[1] + c[2] * c[2] + c[3] * c[3])
    if abs(n - 1.0) > 0.05:
        return None
    return np.array([c[0] / n, c[1] / n, c[2] / n, c[3] / n])


def ref_decode_odometry(fields: dict[str, Any]) -> tm.Odometry:
    ql = [tm._f(c) for c in fields.get("q", (math.nan,) * 4)]
    q_ok = len(ql) == 4 and all(math.isfinite(c) for c in ql)
    q = np.array(ql, dtype=float)
    vel = np.array([tm._f(fields.get("vx")), tm._f(fields.get("vy")), tm._f(fields.get("vz"))])
    if int(fields.get("child_frame_id", 0)) in tm._BODY_FRAMES and q_ok:
        vel = tm.rotate_frd_to_ned(q, vel)
    unit = q_ok and abs(math.sqrt(sum(c * c for c in ql)) - 1.0) < 0.1
    return tm.Odometry(
        t_s=tm._f(fields.get("time_usec")) * 1e-6,
        pos_ned=np.array([tm._f(fields.get("x")), tm._f(fields.get("y")), tm._f(fields.get("z"))]),
        vel_ned=vel,
        q_ned_frd=q if unit else None,
        reset_counter=int(fields.get("reset_counter", 0) or 0),
        quality=int(fields.get("quality", -1) if fields.get("quality") is not None else -1),
    )


def same(a: Any, b: Any) -> bool:
    """Bit-equal floats (NaN == NaN, -0.0 != 0.0), arrays of the same dtype and shape."""
    if a is None or b is None:
        return a is b
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return (isinstance(a, np.ndarray) and isinstance(b, np.ndarray) and a.dtype == b.dtype and a.shape == b.shape
                and a.tobytes() == b.tobytes())
    if isinstance(a, float) or isinstance(b, float):
        return type(a) is type(b) and np.float64(a).tobytes() == np.float64(b).tobytes()
    return type(a) is type(b) and a == b


def odo_same(a: tm.Odometry, b: tm.Odometry) -> bool:
    return all(same(getattr(a, f.name), getattr(b, f.name)) for f in dataclasses.fields(tm.Odometry))


def random_number(r: random.Random) -> Any:
    return r.choice([None, math.nan, math.inf, -math.inf, 0.0, -0.0, 1e308, r.uniform(-1, 1), r.randint(-3, 3), r.uniform(-1e4, 1e4)])


def random_quat(r: random.Random) -> Any:
    k = r.random()
    if k < 0.5:
        v = [r.gauss(0, 1) for _ in range(4)]
        n = math.sqrt(sum(x * x for x in v)) or 1.0
        v = [x / n * r.choice([1.0, 1.0, 1.02, 1.07, 0.9]) for x in v]
    elif k < 0.8:
        v = [random_number(r) for _ in range(4)]
    else:
        v = [r.gauss(0, 1) for _ in range(r.choice([0, 3, 5]))]
    return v


@pytest.mark.filterwarnings("ignore:invalid value:RuntimeWarning")  # a body-frame velocity rotated by inf/NaN
def test_decode_odometry_matches_the_reference():
    r = random.Random(3)
    for i in range(5000):
        f: dict[str, Any] = {k: random_number(r) if r.random() < 0.3 else r.uniform(-50, 50)
                             for k in ("time_usec", "x", "y", "z", "vx", "vy", "vz")}
        f["time_usec"] = abs(f["time_usec"] or 0.0) * 1e6 if r.random() < 0.9 else f["time_usec"]
        if r.random() < 0.95:
            f["q"] = random_quat(r)
        if r.random() < 0.8:
            f["child_frame_id"] = r.choice([0, 1, 8, 12, 12, 12])
        if r.random() < 0.8:
            f["reset_counter"] = r.choice([0, 1, 7, None])
        if r.random() < 0.8:
            f["quality"] = r.choice([None, -1, 0, 50, 100])
        try:
            ref = ref_decode_odometry(f)
        except (TypeError, ValueError) as e:
            with pytest.raises(type(e)):
                tm.decode_odometry(f)
            continue
        got = tm.decode_odometry(f)
        assert odo_same(got, ref), (i, f, got, ref)


def test_unit_quaternion_matches_the_reference():
    r = random.Random(5)
    cases: list[Any] = [None, "abcd", 3.0, [1, 0, 0], [1, 0, 0, 0, 0], [[1.0], [0.0], [0.0], [0.0]], np.ones((4, 1)),
                        np.ones((2, 2)), np.array([1, 0, 0, 0]), np.array([1, 0, 0, 0], dtype=np.float32), ["1.0", "0", "0", "0"],
                        (x for x in (1.0, 0.0, 0.0, 0.0)), [True, False, False, False], [1.0, 0.0, 0.0, "x"]]
    for _ in range(5000):
        q = random_quat(r)
        cases.append(r.choice([q, np.array([math.nan if x is None else x for x in q], dtype=float), tuple(q)]))
    for q in cases:
        q2 = list(q) if isinstance(q, type(x for x in ())) else q  # a generator is used up by one call
        if q2 is not q:
            got, ref = tm.unit_quaternion(iter(q2)), ref_unit_quaternion(iter(q2))
        else:
            got, ref = tm.unit_quaternion(q), ref_unit_quaternion(q)
        assert same(got, ref), (q, got, ref)


def test_make_snapshot_is_the_dataclass():
    kw = dict(now_mono=1.0, connected=True, odom=None, odom_age_s=0.1, q_ned_frd=None, att_t_s=math.nan, att_age_s=0.2, armed=True,
              flight_mode="OFFBOARD", landed_state="IN_AIR", healthy=True, health_known=True, battery_pct=50.0, rc_available=False,
              rc_lost_for_s=0.0, rc_fields=None, link_age_s=0.3)
    a, b = tm.make_snapshot(**kw), tm.Snapshot(**kw)
    assert a == b and type(a) is tm.Snapshot and vars(a) == vars(b)
    assert a.extra == {} and a.extra is not tm.make_snapshot(**kw).extra  # a new dict each, as default_factory
    full = dict(kw, link_rtt_s=0.01, armable=False, home_ok=False, extra={"k": 1})
    assert vars(tm.make_snapshot(**full)) == vars(tm.Snapshot(**full))
    with pytest.raises(dataclasses.FrozenInstanceError):
        a.armed = False  # type: ignore[misc]
    with pytest.raises(TypeError, match="unknown"):
        tm.make_snapshot(**kw, armd=True)
    with pytest.raises(TypeError, match="missing"):
        tm.make_snapshot(**{k: v for k, v in kw.items() if k != "armed"})


def test_yaw_and_tilt_on_floats_equal_the_numpy_versions():
    r = random.Random(9)
    for _ in range(2000):
        v = np.array([r.gauss(0, 1) for _ in range(4)])
        v /= np.linalg.norm(v)
        w, x, y, z = v  # numpy scalars: the arithmetic as it was
        yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        tilt = math.degrees(math.acos(max(-1.0, min(1.0, 1 - 2 * (x * x + y * y)))))
        assert tm.yaw_of(v) == yaw and tm.tilt_deg_of(v) == tilt
