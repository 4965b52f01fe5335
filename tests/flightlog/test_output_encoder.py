"""OutputEncoder.encode writes the control_output row field by field (a fast path): it must give
the very bytes of the generic per-field encoding over schema.OUTPUT_FIELDS, for every output."""

from __future__ import annotations

import math
import random
from typing import Any

import numpy as np
import pytest

from daemon.control.controller import PositionController
from daemon.control.params import ControlParams
from daemon.control.types import ControlInput, ControlOutput, Mode, OffboardSetpoint, Sticks, Takeoff, VehicleState, make_output
from daemon.flightlog import schema


def reference_encode(names: list[str], ts_us: int, seq: int, out: ControlOutput) -> tuple[tuple, bool]:
    """The generic encoder (one loop over OUTPUT_FIELDS), as the flight log was written before."""
    values: list[Any] = [ts_us, seq]
    grew = False
    for name, typ, n in schema.OUTPUT_FIELDS:
        v = getattr(out, name)
        if name == "takeoff_state":
            if v not in names:
                names.append(str(v))
                grew = True
            values.append(names.index(v))
        elif n:
            values.extend(schema.vec(v, n))
        elif typ == "bool":
            values.append(bool(v))
        else:
            values.append(float(v))
    return tuple(values), grew


def law_outputs(n: int, seed: int) -> list[ControlOutput]:
    rng = np.random.default_rng(seed)
    c = PositionController(ControlParams(drag_lin_xy=0.3))
    outs = []
    inputs = [
        ControlInput(Mode.OFFBOARD, offboard=OffboardSetpoint(pos_ned=np.array([1.0, 2.0, -5.0]), vel_ned=np.array([0.5, np.nan, np.nan]))),
        ControlInput(Mode.POSCTL, sticks=Sticks(0.2, -0.3, 0.1, 0.6)),
        ControlInput(Mode.AUTO, auto=Takeoff(3.0)),
        ControlInput(Mode.MANUAL, sticks=Sticks(0.0, 0.1, 0.0, 0.5)),
    ]
    for i in range(n):
        yaw = rng.normal(0.3, 0.5)
        s = VehicleState(t_s=i * 0.02, pos_ned=rng.normal(0, 3, 3), vel_ned=rng.normal(0, 1, 3),
                         q_ned_frd=np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]), yaw_rad=yaw, armed=bool(i % 50))
        outs.append(c.update(s, inputs[(i // 40) % len(inputs)], 0.02))
    return outs


def random_outputs(n: int, seed: int) -> list[ControlOutput]:
    """Outputs not made by the law: any floats (NaN, inf, huge), any truthy values, lists or
    float32 arrays for the vectors, takeoff states the encoder has not seen."""
    r = random.Random(seed)

    def f() -> float:
        return r.choice([math.nan, math.inf, -math.inf, 0.0, -0.0, 1e300, r.uniform(-10, 10)])

    def v(k: int) -> Any:
        vals = [f() for _ in range(k)]
        with np.errstate(over="ignore"):  # 1e300 as float32 is inf, as intended
            return r.choice([np.array(vals), vals, np.array(vals, dtype=np.float32), tuple(vals)])

    def b() -> Any:
        return r.choice([True, False, 0, 1, np.bool_(True), np.bool_(False)])

    outs = []
    for _ in range(n):
        outs.append(make_output(v(4), f(), f(), f(), f(), v(3), v(3), v(3), v(3), v(3), v(3), v(3), b(), b(), f(), b(), b(), b(),
                                r.choice(schema.TAKEOFF_STATES + ("state_a", "state_b")), b(), f()))
    return outs


@pytest.mark.parametrize("make", [law_outputs, random_outputs])
def test_fast_encode_gives_the_generic_bytes(make):
    enc = schema.OutputEncoder()
    ref_names = list(schema.TAKEOFF_STATES)
    outs = make(600, 7)
    for i, out in enumerate(outs):
        row, grew = enc.encode(1000 + i, i, out)
        ref, ref_grew = reference_encode(ref_names, 1000 + i, i, out)
        assert schema.CONTROL_OUTPUT.struct.pack(*row) == schema.CONTROL_OUTPUT.struct.pack(*ref), f"output {i}"
        assert grew == ref_grew
    assert enc.takeoff_states == ref_names


def test_output_fields_order_is_checked():
    # the fast encoder writes OUTPUT_FIELDS' order by hand: a changed schema must not go unnoticed
    saved = schema.OUTPUT_FIELDS
    try:
        schema.OUTPUT_FIELDS = saved[1:] + saved[:1]
        with pytest.raises(RuntimeError, match="OUTPUT_FIELDS changed"):
            schema._check_output_order()
    finally:
        schema.OUTPUT_FIELDS = saved
    schema._check_output_order()
