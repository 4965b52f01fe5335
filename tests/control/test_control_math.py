"""ControlMath: velocity constraint, tilt limit, acceleration -> thrust, thrust margin, attitude."""

import math

import numpy as np
import pytest

from daemon.control import control_math as cm

G = cm.G


def test_constrain_xy_keeps_p_part_first():
    # sum within limit: unchanged
    assert cm.constrain_xy((1.0, 0.0), (1.0, 0.0), 3.0) == pytest.approx((2.0, 0.0))
    # P alone over the limit: only P direction survives, at the limit
    assert cm.constrain_xy((4.0, 0.0), (0.0, 4.0), 2.0) == pytest.approx((2.0, 0.0))
    # P within, P + FF over: all of P plus as much FF as fits, on the circle
    v = cm.constrain_xy((1.0, 0.0), (0.0, 5.0), 2.0)
    assert math.hypot(*v) == pytest.approx(2.0)
    assert v[0] == pytest.approx(1.0)
    # zero P: FF direction at the limit
    assert cm.constrain_xy((0.0, 0.0), (0.0, 5.0), 2.0) == pytest.approx((0.0, 2.0))


def test_limit_tilt():
    bz = (math.sin(1.0), 0.0, math.cos(1.0))
    out = cm.limit_tilt(bz, 0.5)
    assert math.acos(out[2]) == pytest.approx(0.5)
    assert out[1] == 0.0 and out[0] > 0
    assert cm.limit_tilt((0.0, 0.0, 1.0), 0.5) == (0.0, 0.0, 1.0)
    # pointing straight up (inverted): rotated to the limit in some direction
    out = cm.limit_tilt((0.0, 0.0, -1.0), 0.5)
    assert math.acos(out[2]) == pytest.approx(0.5)


def test_acc_to_thrust_hover_and_scaling():
    thr = cm.acc_to_thrust((0.0, 0.0, 0.0), 0.4, 0.8, 0.1)
    assert thr == pytest.approx((0.0, 0.0, -0.4))  # zero acceleration = hover thrust
    thr = cm.acc_to_thrust((0.0, 0.0, -G), 0.4, 0.8, 0.1)
    assert thr[2] == pytest.approx(-0.8)  # one g up = twice the hover thrust
    # horizontal acceleration: the vertical component still carries the weight (tilt compensation)
    thr = cm.acc_to_thrust((3.0, 0.0, 0.0), 0.4, 0.8, 0.1)
    assert thr[2] == pytest.approx(-0.4)
    assert thr[0] == pytest.approx(3.0 * 0.4 / G)
    # never less than thr_min upwards (never downward)
    thr = cm.acc_to_thrust((0.0, 0.0, 50.0), 0.4, 0.8, 0.1)
    assert thr == pytest.approx((0.0, 0.0, -0.1))


def test_acc_to_thrust_tilt_limited():
    thr = cm.acc_to_thrust((50.0, 0.0, 0.0), 0.5, math.radians(30), 0.1)
    assert cm.tilt_of_bodyz((-thr[0], -thr[1], -thr[2])) == pytest.approx(math.radians(30))


def test_thrust_priority_margin_numbers():
    # PX4's PositionControlTest numbers: saturated vertical, horizontal keeps the margin
    thr = cm.thrust_priority((0.5, 0.0, -1.2), 1.0, 0.3)
    assert thr[2] == pytest.approx(-math.sqrt(1.0 - 0.09))
    assert thr[0] == pytest.approx(0.3)
    assert math.hypot(thr[0], thr[2]) == pytest.approx(1.0)
    # not saturated: untouched
    assert cm.thrust_priority((0.1, 0.1, -0.5), 1.0, 0.3) == (0.1, 0.1, -0.5)
    # a margin as large as the maximum never trades the vertical part below the minimum
    thr = cm.thrust_priority((0.6, 0.0, -0.3), 0.5, 0.5, thr_min=0.25)
    assert thr[2] == pytest.approx(-0.25) and math.hypot(thr[0], thr[2]) == pytest.approx(0.5)
    # vertical within limits but total over: horizontal scaled down
    thr = cm.thrust_priority((0.8, 0.0, -0.8), 1.0, 0.3)
    assert thr[2] == -0.8 and math.hypot(thr[0], thr[2]) == pytest.approx(1.0)


@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.5, math.pi])
def test_bodyz_to_attitude_level_is_pure_yaw(yaw):
    cx, cy, cz = cm.bodyz_to_dcm((0.0, 0.0, 1.0), yaw)
    q = cm.dcm_to_quat(cx, cy, cz)
    assert abs(cm.wrap_pi(cm.yaw_from_quat(q) - yaw)) < 1e-9
    roll, pitch, y = cm.dcm_to_euler(cx, cy, cz)
    assert roll == pytest.approx(0.0, abs=1e-12) and pitch == pytest.approx(0.0, abs=1e-12)


def test_bodyz_to_attitude_axes():
    """The seed: z along the thrust, x from the yaw direction, y = z x x, R = [x y z]."""
    bz = np.array([0.3, -0.2, 0.9])
    cx, cy, cz = (np.array(c) for c in cm.bodyz_to_dcm(tuple(bz), 0.4))
    assert np.allclose(cz, bz / np.linalg.norm(bz))
    R = np.column_stack([cx, cy, cz])
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    assert np.allclose(cy, np.cross(cz, cx))
    # x lies in the vertical plane of the heading: perpendicular to y_C = (-sin, cos, 0)
    assert np.dot(cx, [-math.sin(0.4), math.cos(0.4), 0.0]) == pytest.approx(0.0, abs=1e-12)
    assert np.dot(cx, [math.cos(0.4), math.sin(0.4), 0.0]) > 0
    # the quaternion rotates body z onto bz
    q = cm.dcm_to_quat(tuple(cx), tuple(cy), tuple(cz))
    assert np.allclose(cm.quat_to_dcm(q)[2], cz)


def test_bodyz_zero_vector_is_level_and_horizontal_thrust_defined():
    _, _, cz = cm.bodyz_to_dcm((0.0, 0.0, 0.0), 1.0)
    assert cz == (0.0, 0.0, 1.0)
    cx, cy, cz = cm.bodyz_to_dcm((1.0, 0.0, 0.0), 1.0)
    assert all(map(math.isfinite, cx + cy + cz))


def test_euler_matches_bodyz_attitude():
    """ALTCTL relies on it: bodyz_to_dcm of euler's z axis with the same yaw gives euler's R."""
    ex = cm.euler_to_dcm(0.2, -0.3, 1.1)
    got = cm.bodyz_to_dcm(ex[2], 1.1)
    assert np.allclose(np.array(got), np.array(ex), atol=1e-12)
    assert cm.dcm_to_euler(*ex) == pytest.approx((0.2, -0.3, 1.1))


def test_deadzone_and_expo():
    assert cm.deadzone(0.05, 0.1) == 0.0
    assert cm.deadzone(1.0, 0.1) == 1.0 and cm.deadzone(-1.0, 0.1) == -1.0
    assert cm.deadzone(0.55, 0.1) == pytest.approx(0.5)
    assert cm.expo(1.0, 0.6) == 1.0 and cm.expo(0.5, 0.0) == 0.5
    assert cm.expo(0.5, 0.6) == pytest.approx(0.4 * 0.5 + 0.6 * 0.125)


def test_wrap_pi():
    assert cm.wrap_pi(3 * math.pi) == pytest.approx(-math.pi)
    assert cm.wrap_pi(-0.5) == -0.5
    assert cm.wrap_pi(2 * math.pi + 0.1) == pytest.approx(0.1)
