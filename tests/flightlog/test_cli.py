"""``offboardd replay`` and ``offboardd plot`` from the command line: exit codes and output."""

from __future__ import annotations

import dataclasses
import os
import struct

import pytest

from daemon import cli
from daemon.control.params import ControlParams
from daemon.flightlog.recorder import FlightRecorder
from .flightlog_helpers import AT_REAL, fly, script_real

from .test_replay import tamper_output


@pytest.fixture(scope="module")
def real_log(tmp_path_factory):
    from daemon.control.controller import PositionController

    d = tmp_path_factory.mktemp("real")
    rec = FlightRecorder(d)
    p = ControlParams()
    fly(rec, PositionController, p, n=800, vehicle="attitude", script_fn=script_real, at=AT_REAL,
        changed=dataclasses.replace(p, xy_vel_p_acc=2.2))
    assert rec.close()
    (path,) = d.glob("*.ulg")
    return path


@pytest.fixture
def log_copy(real_log, tmp_path):
    p = tmp_path / real_log.name
    p.write_bytes(real_log.read_bytes())
    return p


def test_replay_identical_exit_0(real_log, capsys):
    assert cli.main(["replay", str(real_log)]) == 0
    out = capsys.readouterr().out
    assert "800 ticks" in out and "identical to the flown output" in out


def test_replay_other_profile_prints_differences_exit_0(real_log, tmp_path, capsys):
    cfg = tmp_path / "offboardd.yaml"
    cfg.write_text("profiles:\n  stiff:\n    extends: px4_default\n    MPC_XY_P: 1.5\n    MPC_Z_VEL_P_ACC: 6.0\n")
    assert cli.main(["replay", str(real_log), "--config", str(cfg), "--profile", "stiff"]) == 0
    out = capsys.readouterr().out
    assert "MPC_XY_P" in out and "MPC_Z_VEL_P_ACC" in out
    assert "max |diff|" in out and "vel_sp_ned" in out and "open loop" in out


def test_replay_with_the_flown_profile_by_name_is_identical(real_log, capsys):
    # the log flew ControlParams() (= the px4_default profile), then a gain change in flight:
    # naming the flown profile is the determinism check, the change in flight is followed
    assert cli.main(["replay", str(real_log), "--profile", "px4_default"]) == 0
    out = capsys.readouterr().out
    assert "the same gains as flown" in out and "determinism check passed" in out


def test_replay_unknown_profile_exit_78(real_log, capsys):
    assert cli.main(["replay", str(real_log), "--profile", "no_such_profile"]) == 78
    assert "no_such_profile" in capsys.readouterr().err


def test_replay_determinism_failure_exit_1(log_copy, capsys):
    tamper_output(log_copy, 500)
    assert cli.main(["replay", str(log_copy)]) == 1
    out = capsys.readouterr().out
    assert "determinism check FAILED" in out and "thrust" in out


def test_replay_corrupt_log_exit_65_names_file_and_offset(log_copy, capsys):
    data = bytearray(log_copy.read_bytes())
    off = len(data) // 2
    # find a message boundary after the middle, and break its type byte
    pos = 16
    while pos < off:
        size = struct.unpack_from("<H", data, pos)[0]
        pos += 3 + size
    data[pos + 2] = 0xEE
    log_copy.write_bytes(bytes(data))
    assert cli.main(["replay", str(log_copy)]) == 65
    err = capsys.readouterr().err
    assert f"{log_copy}: offset {pos}: unknown message type" in err


def test_replay_truncated_log_exit_65_unless_allowed(log_copy, capsys):
    data = log_copy.read_bytes()
    log_copy.write_bytes(data[: len(data) - 7])
    assert cli.main(["replay", str(log_copy)]) == 65
    assert "truncated" in capsys.readouterr().err
    assert cli.main(["replay", str(log_copy), "--allow-truncated"]) == 0
    assert "identical" in capsys.readouterr().out


def test_replay_not_a_ulog_exit_65(tmp_path, capsys):
    p = tmp_path / "x.ulg"
    p.write_text("hello")
    assert cli.main(["replay", str(p)]) == 65
    assert str(p) in capsys.readouterr().err


def _is_png(path) -> bool:
    with open(path, "rb") as fh:
        return fh.read(8) == b"\x89PNG\r\n\x1a\n"


def test_plot_writes_a_png(real_log, tmp_path, monkeypatch, capsys):
    import matplotlib  # noqa: F401 -- test extra: missing it fails, not skips
    monkeypatch.setenv("MPLBACKEND", "Agg")
    out = tmp_path / "flight.png"
    assert cli.main(["plot", str(real_log), "-o", str(out)]) == 0
    assert _is_png(out) and os.path.getsize(out) > 50_000
    assert str(out) in capsys.readouterr().out


def test_plot_corrupt_log_exit_65(log_copy, tmp_path, capsys):
    data = log_copy.read_bytes()
    log_copy.write_bytes(data[:5000])
    out = tmp_path / "x.png"
    assert cli.main(["plot", str(log_copy), "-o", str(out)]) == 65
    assert "truncated" in capsys.readouterr().err and not out.exists()


def test_plot_without_matplotlib_is_a_clear_error(real_log, tmp_path, monkeypatch, capsys):
    import builtins

    real_import = builtins.__import__

    def no_mpl(name, *a, **kw):
        if name.startswith("matplotlib"):
            raise ImportError("No module named 'matplotlib'")
        return real_import(name, *a, **kw)

    monkeypatch.setattr(builtins, "__import__", no_mpl)
    assert cli.main(["plot", str(real_log), "-o", str(tmp_path / "x.png")]) == 69
    assert "pip install 'offboardd[plot]'" in capsys.readouterr().err


def test_replay_plot_writes_a_png(real_log, tmp_path, monkeypatch):
    import matplotlib  # noqa: F401 -- test extra: missing it fails, not skips
    cfg = tmp_path / "c.yaml"
    cfg.write_text("profiles:\n  soft:\n    extends: px4_default\n    MPC_XY_VEL_P_ACC: 1.0\n")
    out = tmp_path / "replay.png"
    assert cli.main(["replay", str(real_log), "--config", str(cfg), "--profile", "soft", "--plot", str(out)]) == 0
    assert _is_png(out)


def test_a_flight_without_ticks_replays_to_nothing_and_does_not_plot(tmp_path, capsys):
    rec = FlightRecorder(tmp_path)
    rec.start_flight(ControlParams())
    rec.end_flight()
    assert rec.close()
    (path,) = tmp_path.glob("*.ulg")
    assert cli.main(["replay", str(path)]) == 0
    assert "0 ticks" in capsys.readouterr().out
    assert cli.main(["plot", str(path), "-o", str(tmp_path / "x.png")]) == 65
    assert "no ticks to plot" in capsys.readouterr().err
