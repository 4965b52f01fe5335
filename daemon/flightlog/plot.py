"""The tuning plots of a flight log: setpoint against response per axis, events, loop timing.

matplotlib is optional (the ``plot`` extra) and imported only here, when a plot is made; it
is used through its object API with the Agg canvas, so no GUI backend or global pyplot state
is involved.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from daemon.flightlog.reader import FlightLog

AXES = ("north", "east", "down")
ACC_VIEW_LIMIT = 30.0  # m/s^2: beyond this an acceleration is a marker, not something flown


class PlotUnavailable(RuntimeError):
    pass


def _figure(width: float, height: float) -> Any:
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError as exc:
        raise PlotUnavailable(
            f"plotting needs matplotlib, which is not installed ({exc}); install it with: pip install 'offboardd[plot]'"
        ) from None
    fig = Figure(figsize=(width, height), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def euler_from_q(q: np.ndarray) -> np.ndarray:
    """(n, 4) quaternions w x y z -> (n, 3) roll, pitch, yaw (rad), ZYX like PX4's Eulerf."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.stack([roll, pitch, yaw], axis=1)


def body_z_ned(q: np.ndarray) -> np.ndarray:
    """(n, 4) quaternions w x y z -> (n, 3) the body z axis (FRD down) expressed in NED."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.stack([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)], axis=1)


def _clip_ylim(ax: Any, limit: float, *series: np.ndarray) -> None:
    """Scale the view to the values within +-limit when some are beyond it: the law's
    "stay on the ground" acceleration setpoint (100 m/s^2) would flatten the flight."""
    data = np.concatenate([np.asarray(x, dtype=float).ravel() for x in series])
    data = data[np.isfinite(data)]
    inside = data[np.abs(data) <= limit]
    if inside.size and inside.size < data.size:
        lo, hi = float(inside.min()), float(inside.max())
        pad = 0.1 * max(hi - lo, 0.5)
        ax.set_ylim(lo - pad, hi + pad)
        ax.text(0.01, 0.97, "off-scale values not shown", transform=ax.transAxes, fontsize=6, va="top", color="0.4")


def _mark_events(ax: Any, flight: FlightLog, t0_us: int, legend: bool = False, label: bool = False) -> None:
    for ev in flight.events:
        t = (ev.t_us - t0_us) / 1e6
        if ev.kind.startswith("failsafe"):
            ax.axvline(t, color="red", lw=1.2, alpha=0.8, label="failsafe" if legend else None)
            legend = False
            if label:
                ax.text(t, 1.0, " " + ev.fields.get("reason", ev.kind), transform=ax.get_xaxis_transform(),
                        rotation=90, va="top", ha="left", fontsize=6, color="red")
        elif ev.kind in ("supervisor", "vehicle_mode", "mode", "params_changed"):
            ax.axvline(t, color="0.5", lw=0.8, ls=":", alpha=0.8)


def plot_flight(flight: FlightLog, out: str | os.PathLike) -> str:
    """Write the standard plots of ``flight`` to ``out`` (PNG, or any format by suffix)."""
    vs = flight.topic("vehicle_state").records
    co = flight.topic("control_output").records
    lt = flight.topic("loop_timing").records
    if len(vs) == 0:
        raise ValueError(f"{flight.path}: no ticks to plot")
    t0 = int(vs["timestamp"][0])
    tv = (vs["timestamp"].astype(np.int64) - t0) / 1e6
    to = (co["timestamp"].astype(np.int64) - t0) / 1e6
    tt = (lt["timestamp"].astype(np.int64) - t0) / 1e6

    fig = _figure(16, 20)
    grid = fig.subplots(7, 3, sharex=True, squeeze=False)
    title = f"{os.path.basename(flight.path)}  ({flight.info.get('log_kind', '?')}"
    if "profile" in flight.info:
        title += f", profile {flight.info['profile']}"
    fig.suptitle(title + ")")

    def pair(ax: Any, t_act: np.ndarray, act: np.ndarray, t_sp: np.ndarray, sp: np.ndarray, label: str, unit: str) -> None:
        ax.plot(t_act, act, color="C0", lw=1.0, label="actual")
        ax.plot(t_sp, sp, color="C1", lw=1.0, ls="--", label="setpoint")
        ax.set_ylabel(f"{label} [{unit}]")
        ax.grid(True, alpha=0.3)

    for i, name in enumerate(AXES):
        pair(grid[0][i], tv, vs["pos_ned"][:, i], to, co["pos_sp_ned"][:, i], f"pos {name}", "m")
        pair(grid[1][i], tv, vs["vel_ned"][:, i], to, co["vel_sp_ned"][:, i], f"vel {name}", "m/s")
        pair(grid[2][i], tv, vs["acc_ned"][:, i], to, co["acc_sp_ned"][:, i], f"acc {name}", "m/s²")
        _clip_ylim(grid[2][i], ACC_VIEW_LIMIT, vs["acc_ned"][:, i], co["acc_sp_ned"][:, i])
    att = np.degrees(euler_from_q(np.asarray(vs["q_ned_frd"], dtype=float)))
    att_sp = np.degrees(np.stack([co["roll_rad"], co["pitch_rad"], co["yaw_rad"]], axis=1)) if len(co) else np.zeros((0, 3))
    for i, name in enumerate(("roll", "pitch", "yaw")):
        pair(grid[3][i], tv, att[:, i], to, att_sp[:, i], name, "deg")
    # actual thrust vector: the collective commanded along the body's -z axis as actually
    # oriented (the tilt the vehicle really flew), against the thrust vector setpoint
    at = np.clip(np.searchsorted(vs["seq"], co["seq"]), 0, len(vs) - 1)
    thrust_act = -body_z_ned(np.asarray(vs["q_ned_frd"][at], dtype=float)) * np.asarray(co["thrust"], dtype=float)[:, None]
    for i, name in enumerate(AXES):
        ax = grid[4][i]
        ax.plot(to, co["term_p"][:, i], lw=0.9, label="P")
        ax.plot(to, co["term_i"][:, i], lw=0.9, label="I")
        ax.plot(to, co["term_d"][:, i], lw=0.9, label="D")
        _clip_ylim(ax, ACC_VIEW_LIMIT, co["term_p"][:, i], co["term_i"][:, i], co["term_d"][:, i])
        ax.set_ylabel(f"PID {name} [m/s²]")
        ax.grid(True, alpha=0.3)
        ax = grid[5][i]
        ax.plot(to, thrust_act[:, i], color="C0", lw=1.0, label="actual")
        ax.plot(to, co["thrust_ned"][:, i], color="C1", lw=1.0, ls="--", label="setpoint")
        ax.set_ylabel(f"thrust {name} [1]")
        ax.grid(True, alpha=0.3)
    ax = grid[6][0]
    ax.plot(to, co["thrust"], color="C1", lw=1.0, label="collective thrust sp")
    ax.plot(to, co["hover_thrust"], color="C2", lw=1.0, label="hover thrust est.")
    sat = np.asarray(co["saturated_xy"], dtype=bool) | np.asarray(co["saturated_z"], dtype=bool)
    if sat.any():
        ax.fill_between(to, 0, 1, where=sat, color="orange", alpha=0.2, transform=ax.get_xaxis_transform(), label="saturated")
    ax.set_ylabel("thrust [1]")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right", fontsize=7)
    ax = grid[6][1]
    ax.plot(tt, lt["dt_s"] * 1e3, lw=0.8, label="dt")
    ax.plot(tt, lt["jitter_s"] * 1e3, lw=0.8, label="jitter")
    ax.plot(tt, lt["state_age_s"] * 1e3, lw=0.8, label="state age")
    ax.plot(tt, lt["compute_s"] * 1e3, lw=0.8, label="compute")
    ax.set_ylabel("loop timing [ms]")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right", fontsize=7)
    ax = grid[6][2]
    ax.step(tv, np.asarray(vs["armed"], dtype=float), where="post", label="armed")
    ax.step(to, np.asarray(co["landed"], dtype=float) * 0.9, where="post", label="landed")
    ax.step(to, np.asarray(co["failsafe_setpoint"], dtype=float) * 0.8, where="post", label="failsafe sp")
    ax.step(to, np.asarray(co["input_valid"], dtype=float) * 0.7, where="post", label="input valid")
    ax.set_ylabel("flags")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right", fontsize=7)

    for r, row in enumerate(grid):
        for c, ax in enumerate(row):
            _mark_events(ax, flight, t0, legend=(r == 0 and c == 0), label=(r == 0))
    grid[0][0].legend(loc="upper right", fontsize=7)
    grid[4][0].legend(loc="upper right", fontsize=7)
    for ax in grid[-1]:
        ax.set_xlabel("time [s]")
    out = os.fspath(out)
    fig.savefig(out)
    return out


def plot_replay(result: Any, out: str | os.PathLike) -> str:
    """Flown vs replayed output of a ``replay.ReplayResult`` (the fields that differ, or the main ones)."""
    # what a tuner looks at first; the quaternion and thrust vector repeat roll/pitch/thrust
    priority = ["thrust", "roll_rad", "pitch_rad", "yaw_rad", "vel_sp_ned", "acc_sp_ned", "term_i", "hover_thrust"]
    differing = {d.name for d in result.diffs if d.n_differ}
    names = [n for n in priority if n in differing] or ["thrust", "roll_rad", "pitch_rad"]
    rows = []
    for n in names:
        k = result.flown[n].shape[1] if result.flown[n].ndim == 2 else 1
        rows.extend((n, i, k) for i in range(k))
    rows = rows[:12]
    fig = _figure(12, max(3.0, 2.0 * len(rows)))
    axes = fig.subplots(len(rows), 1, sharex=True, squeeze=False)
    fig.suptitle(f"replay of {os.path.basename(result.path)}: flown vs replayed")
    for ax, (n, i, k) in zip(axes[:, 0], rows):
        ax.plot(result.t_s, result.flown[n][:, i], lw=1.0, label="flown")
        ax.plot(result.t_s, result.replayed[n][:, i], lw=1.0, ls="--", label="replayed")
        if n.startswith(("acc", "term")):
            _clip_ylim(ax, ACC_VIEW_LIMIT, result.flown[n][:, i], result.replayed[n][:, i])
        ax.set_ylabel(f"{n}[{i}]" if k > 1 else n)
        ax.grid(True, alpha=0.3)
    axes[0, 0].legend(loc="upper right", fontsize=7)
    axes[-1, 0].set_xlabel("time [s]")
    out = os.fspath(out)
    fig.savefig(out)
    return out

