"""daemon.logging_setup: JSON lines off a terminal, console on one, level from the config."""

from __future__ import annotations

import enum
import io
import json
import logging
import os
import pty
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import structlog

from daemon.config import LogConfig
from daemon.logging_setup import choose_format, setup_from_config, setup_logging

REPO = Path(__file__).resolve().parents[2]


class _State(enum.Enum):
    ENGAGED = 1


@pytest.fixture(autouse=True)
def _restore_structlog():
    yield
    structlog.reset_defaults()
    for h in list(logging.getLogger().handlers):
        if getattr(h, "_offboardd", False):
            logging.getLogger().removeHandler(h)


def test_json_lines_are_strict_json_with_fields():
    buf = io.StringIO()
    assert setup_logging("info", "json", buf) == "json"
    log = structlog.get_logger("t")
    log.warning("failsafe", reason="position_stale", age_s=0.41, pos_ned=np.array([1.0, np.nan, 2.0]),
                state=_State.ENGAGED, bound_s=float("inf"))
    log.debug("not shown")
    lines = buf.getvalue().splitlines()
    assert len(lines) == 1
    ev = json.loads(lines[0], parse_constant=lambda c: pytest.fail(f"non-strict JSON {c}"))
    assert ev["event"] == "failsafe" and ev["level"] == "warning"
    assert ev["reason"] == "position_stale" and ev["age_s"] == 0.41
    assert ev["pos_ned"] == [1.0, None, 2.0] and ev["state"] == "ENGAGED" and ev["bound_s"] is None
    assert ev["timestamp"].endswith("Z")


def test_exceptions_are_one_json_line():
    buf = io.StringIO()
    setup_logging("info", "json", buf)
    try:
        raise ValueError("boom")
    except ValueError:
        structlog.get_logger().exception("crashed")
    lines = buf.getvalue().splitlines()
    assert len(lines) == 1
    assert "ValueError: boom" in json.loads(lines[0])["exception"]


def test_level_filters_and_reconfigure_applies_to_existing_loggers():
    buf = io.StringIO()
    setup_logging("warning", "json", buf)
    log = structlog.get_logger()  # obtained before the reload
    log.info("hidden")
    setup_logging("debug", "json", buf)  # SIGHUP reload with a new level
    log.debug("visible")
    events = [json.loads(x)["event"] for x in buf.getvalue().splitlines()]
    assert events == ["visible"]


def test_console_renderer_is_not_json():
    buf = io.StringIO()
    assert setup_logging("info", "console", buf) == "console"
    structlog.get_logger().info("engaged", mode="POSCTL")
    out = buf.getvalue()
    assert "engaged" in out and "mode=POSCTL" in out
    with pytest.raises(json.JSONDecodeError):
        json.loads(out)


def test_auto_picks_by_terminal():
    assert choose_format("auto", io.StringIO()) == "json"  # a pipe/file/journald
    master, slave = pty.openpty()
    try:
        with os.fdopen(slave, "w", closefd=False) as tty:
            assert choose_format("auto", tty) == "console"
            assert choose_format("json", tty) == "json"
    finally:
        os.close(master)
        os.close(slave)


def test_bad_level_or_format_is_an_error():
    with pytest.raises(ValueError, match="unknown log level"):
        setup_logging("verbose", "json", io.StringIO())
    with pytest.raises(ValueError, match="unknown log format"):
        setup_logging("info", "xml", io.StringIO())


def test_from_config_and_stdlib_libraries():
    buf = io.StringIO()
    assert setup_from_config(LogConfig(level="info", format="json"), buf) == "json"
    logging.getLogger("mavsdk.something").warning("library says %s", "hi")
    logging.getLogger("mavsdk.something").info("chatter")
    lines = buf.getvalue().splitlines()
    assert len(lines) == 1  # info from a library is below its warning floor
    ev = json.loads(lines[0])  # a library's line is JSON too
    assert ev["event"] == "library says hi" and ev["level"] == "warning" and ev["logger"] == "mavsdk.something"


def test_stderr_that_is_a_pipe_gets_json_in_a_process():
    code = ("from daemon.logging_setup import setup_logging; import structlog; "
            "setup_logging('info', 'auto'); structlog.get_logger().info('ready', socket='/run/x.sock')")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, cwd=REPO)
    assert r.returncode == 0, r.stderr
    ev = json.loads(r.stderr.strip().splitlines()[-1])
    assert ev["event"] == "ready" and ev["socket"] == "/run/x.sock"


def test_journald_stream_gets_syslog_priority_prefix(tmp_path):
    """Under systemd stderr is $JOURNAL_STREAM: each JSON line gets journald's "<N>" priority prefix."""
    path = tmp_path / "journal"
    with open(path, "w") as stream:
        st = os.fstat(stream.fileno())
        env = {"JOURNAL_STREAM": f"{st.st_dev}:{st.st_ino}"}
        assert setup_logging("debug", "auto", stream, env=env) == "json"
        log = structlog.get_logger()
        log.debug("tick")
        log.info("ready")
        log.warning("failsafe", reason="tilt")
        log.error("hold_refused")
    lines = path.read_text().splitlines()
    assert [ln[:3] for ln in lines] == ["<7>", "<6>", "<4>", "<3>"]
    assert json.loads(lines[2][3:])["reason"] == "tilt"  # the rest of the line is the JSON object
    assert "_priority" not in lines[2]
    # a different stream (e.g. stderr redirected to a file by hand): plain JSON, no prefix
    other = tmp_path / "other"
    with open(other, "w") as stream:
        setup_logging("info", "json", stream, env=env)
        structlog.get_logger().warning("x")
    assert other.read_text().startswith("{")
