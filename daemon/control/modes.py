"""Per-mode flags: which of the seed's loops run in each mode.

The seed reads PX4's ``vehicle_control_mode`` flags (``flag_control_manual_enabled``,
``..._altitude_enabled``, ``..._climb_rate_enabled``, ``..._position_enabled``,
``..._velocity_enabled``); this table is that message for our five modes, and
``begin_tick`` is the seed's "in the normal control modes" preamble.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

from .types import Mode


@dataclass(frozen=True)
class ModeFlags:
    manual: bool  # sticks are the setpoint source (control_manual)
    climb_rate: bool  # vertical velocity loop runs (else throttle -> thrust)
    altitude: bool  # vertical position loop may run (altitude hold)
    velocity: bool  # horizontal velocity loop runs (else sticks -> roll/pitch)
    position: bool  # horizontal position loop may run (position hold)
    offboard: bool
    auto: bool


MODE_FLAGS: dict[Mode, ModeFlags] = {
    Mode.MANUAL: ModeFlags(manual=True, climb_rate=False, altitude=False, velocity=False, position=False, offboard=False, auto=False),
    Mode.ALTCTL: ModeFlags(manual=True, climb_rate=True, altitude=True, velocity=False, position=False, offboard=False, auto=False),
    Mode.POSCTL: ModeFlags(manual=True, climb_rate=True, altitude=True, velocity=True, position=True, offboard=False, auto=False),
    Mode.OFFBOARD: ModeFlags(manual=False, climb_rate=True, altitude=True, velocity=True, position=True, offboard=True, auto=False),
    Mode.AUTO: ModeFlags(manual=False, climb_rate=True, altitude=True, velocity=True, position=True, offboard=False, auto=True),
}


def mode_flags(mode: Mode) -> ModeFlags:
    return MODE_FLAGS[mode]


class LoopFlags(NamedTuple):
    """The seed's per-tick flags (same names)."""

    run_pos_control: bool
    run_alt_control: bool
    pos_hold_engaged: bool
    alt_hold_engaged: bool


def begin_tick(mode: Mode, pos_hold_engaged: bool, alt_hold_engaged: bool) -> LoopFlags:
    """Seed: ``_run_pos_control = true; _run_alt_control = true;`` then no position hold outside
    posctl (``_pos_hold_engaged = false``) and no altitude hold outside altctl/posctl.

    ``control_manual`` may clear ``run_*`` afterwards (sticks deflected = velocity, not hold).
    """
    manual_pos = mode is Mode.POSCTL
    manual_alt = mode in (Mode.ALTCTL, Mode.POSCTL)
    return LoopFlags(True, True, pos_hold_engaged and manual_pos, alt_hold_engaged and manual_alt)
