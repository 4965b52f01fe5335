"""The simulated autopilot's parameter store, with PX4's parameter protocol semantics.

Seeded from a clean PX4 SITL boot (``px4_params.yaml``, 903 parameters of SIH quadrotor X), plus a
few overrides that describe the sim's own setup (the virtual transmitter's channel map). Values
keep PX4's types: INT32 parameters travel *bytewise* in PARAM_VALUE.param_value (the int's bytes
in the float's place), which is how PX4 encodes them and how MAVSDK decodes a PX4 autopilot.

PX4 accepts any value of the right name in PARAM_SET (no range check) and answers with
PARAM_VALUE; an unknown name gets no answer at all (MAVSDK times out). We do the same on MAVLink;
the control channel, which serves people and tests, rejects unknown names with a clear error.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from importlib import resources
from typing import Callable, Iterator

import yaml

from pymavlink.dialects.v20 import common as mavlink

INT32 = mavlink.MAV_PARAM_TYPE_INT32  # 6
REAL32 = mavlink.MAV_PARAM_TYPE_REAL32  # 9

# The sim's own setup on top of the SITL seed. PX4 SITL ran without RC (COM_RC_IN_MODE=1,
# RC_MAP_* = 0); the sim has a virtual transmitter, calibrated and mapped like a mode-2 radio with
# a six-position flight-mode switch on channel 5. Everything else is PX4's value.
SIM_OVERRIDES: dict[str, float | int] = {
    "RC_MAP_ROLL": 1,
    "RC_MAP_PITCH": 2,
    "RC_MAP_THROTTLE": 3,
    "RC_MAP_YAW": 4,
    "RC_MAP_FLTMODE": 5,
    "RC_CHAN_CNT": 8,
    # COM_FLTMODEn: PX4's values (0 Manual, 1 Altitude, 2 Position, 3 Mission, 4 Hold, 5 Return,
    # 7 Offboard, 11 Land). Slot n is PWM band n of RC_MAP_FLTMODE.
    "COM_FLTMODE1": 2,
    "COM_FLTMODE2": 1,
    "COM_FLTMODE3": 0,
    "COM_FLTMODE4": 4,
    "COM_FLTMODE5": 11,
    "COM_FLTMODE6": 7,
}


class ParamError(ValueError):
    """A parameter name or value that the store cannot take; the message names it."""


@dataclass(frozen=True)
class Param:
    name: str
    ptype: int  # INT32 or REAL32
    value: float | int


def _load_seed() -> dict[str, tuple[int, float | int]]:
    text = resources.files("daemon.sim").joinpath("px4_params.yaml").read_text()
    loader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
    raw = yaml.load(text, Loader=loader)
    out: dict[str, tuple[int, float | int]] = {}
    for name, (tname, value) in raw.items():
        if tname == "INT32":
            out[name] = (INT32, int(value))
        else:
            out[name] = (REAL32, float(value))
    return out


def encode_value(ptype: int, value: float | int) -> float:
    """PX4's bytewise encoding of a value for PARAM_VALUE/PARAM_SET.param_value."""
    if ptype == INT32:
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return float(value)


def decode_value(ptype: int, raw: float) -> float | int:
    """Inverse of encode_value for a float received in PARAM_SET."""
    if ptype == INT32:
        return struct.unpack("<i", struct.pack("<f", raw))[0]
    return float(raw)


class ParamStore:
    """Name -> (type, value), in PX4's order (sorted by name, which is how PX4 indexes them)."""

    def __init__(self, overrides: dict[str, float | int] | None = None) -> None:
        self._values = _load_seed()
        for name, value in SIM_OVERRIDES.items():
            self._set_checked(name, value)
        self._names = sorted(self._values)
        self._index = {n: i for i, n in enumerate(self._names)}
        self._listeners: list[Callable[[Param], None]] = []
        for name, value in (overrides or {}).items():
            self.set(name, value)

    # -- reading -------------------------------------------------------------------------
    def __contains__(self, name: str) -> bool:
        return name in self._values

    def __len__(self) -> int:
        return len(self._names)

    def get(self, name: str) -> float | int:
        try:
            return self._values[name][1]
        except KeyError:
            raise ParamError(f"unknown parameter {name!r}") from None

    def f(self, name: str) -> float:
        return float(self.get(name))

    def i(self, name: str) -> int:
        return int(self.get(name))

    def param(self, name: str) -> Param:
        ptype, value = self._values[name]
        return Param(name, ptype, value)

    def index_of(self, name: str) -> int:
        return self._index[name]

    def by_index(self, index: int) -> Param | None:
        if 0 <= index < len(self._names):
            return self.param(self._names[index])
        return None

    def __iter__(self) -> Iterator[Param]:
        for name in self._names:
            yield self.param(name)

    # -- writing -------------------------------------------------------------------------
    def on_change(self, listener: Callable[[Param], None]) -> None:
        self._listeners.append(listener)

    def _set_checked(self, name: str, value: float | int | str) -> Param:
        if name not in self._values:
            raise ParamError(f"unknown parameter {name!r}")
        ptype = self._values[name][0]
        try:
            if ptype == INT32:
                fv = float(value)
                if not fv.is_integer():
                    raise ParamError(f"{name} is INT32; {value!r} is not an integer")
                v: float | int = int(fv)
                if not -(2**31) <= v < 2**31:
                    raise ParamError(f"{name}: {value!r} does not fit INT32")
            else:
                v = float(value)
                if not math.isfinite(v):
                    raise ParamError(f"{name}: {value!r} is not a finite number")
        except (TypeError, ValueError) as exc:
            if isinstance(exc, ParamError):
                raise
            raise ParamError(f"{name}: {value!r} is not a number") from None
        self._values[name] = (ptype, v)
        return Param(name, ptype, v)

    def set(self, name: str, value: float | int | str) -> Param:
        """Set a value (type-checked against the parameter's PX4 type); notifies listeners."""
        p = self._set_checked(name, value)
        for listener in self._listeners:
            listener(p)
        return p

    def set_raw(self, name: str, raw: float) -> Param | None:
        """PARAM_SET as PX4 handles it: the float's bytes decoded with the stored type.

        Returns None for an unknown name (PX4 sends nothing back then)."""
        if name not in self._values:
            return None
        ptype = self._values[name][0]
        value = decode_value(ptype, raw)
        if ptype == REAL32 and not math.isfinite(value):
            return None  # PX4 ignores NaN/inf for floats
        self._values[name] = (ptype, value)
        p = Param(name, ptype, value)
        for listener in self._listeners:
            listener(p)
        return p


def parse_assignment(text: str) -> tuple[str, str]:
    """'NAME=VALUE' from the command line -> (NAME, VALUE); raises ParamError naming the text."""
    name, sep, value = text.partition("=")
    name = name.strip()
    if not sep or not name or not value.strip():
        raise ParamError(f"--param {text!r}: expected NAME=VALUE")
    return name, value.strip()
