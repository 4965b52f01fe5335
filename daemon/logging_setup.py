"""structlog set-up: events with fields, JSON lines for journald, a readable console on a tty.

``setup_logging(level, fmt)`` may be called again (SIGHUP reload): loggers obtained earlier with
``structlog.get_logger()`` follow the new settings because they are not cached.

JSON output is strict JSON (one object per line): NaN/inf become null, numpy values plain
numbers and lists, enums their names, so a consumer never meets ``NaN`` literals.
"""

from __future__ import annotations

import dataclasses
import enum
import json
import logging
import math
import os
import sys
from collections.abc import Mapping
from typing import IO, Any

import structlog

LEVELS = {"debug": logging.DEBUG, "info": logging.INFO, "warning": logging.WARNING, "error": logging.ERROR}


def _plain(v: Any) -> Any:
    if v is None or isinstance(v, (bool, str, int)):
        return v
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, enum.Enum):
        return v.name
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple, set, frozenset)):
        return [_plain(x) for x in v]
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return {f.name: _plain(getattr(v, f.name)) for f in dataclasses.fields(v)}
    tolist = getattr(v, "tolist", None)  # numpy arrays and scalars
    if callable(tolist):
        return _plain(tolist())
    return str(v)


def _plain_values(logger: Any, method: str, event_dict: dict[str, Any]) -> dict[str, Any]:
    return {k: _plain(v) for k, v in event_dict.items()}


def _dumps(obj: Any, **kw: Any) -> str:
    return json.dumps(obj, allow_nan=False, separators=(",", ":"), default=str)


# syslog priorities: journald reads a "<N>" line prefix (SyslogLevelPrefix=, on by default) and
# strips it, so `journalctl -p warning` works on JSON lines too.
_SYSLOG_PRIORITY = {"debug": 7, "info": 6, "warning": 4, "warn": 4, "error": 3, "exception": 3, "critical": 2}


def is_journal(stream: IO[str], env: Mapping[str, str] | None = None) -> bool:
    """True when ``stream`` is the journald stream systemd connected ($JOURNAL_STREAM = dev:inode)."""
    env = os.environ if env is None else env
    value = env.get("JOURNAL_STREAM", "")
    if not value:
        return False
    try:
        dev, ino = (int(x) for x in value.split(":"))
        st = os.fstat(stream.fileno())
    except (ValueError, OSError, AttributeError):
        return False
    return (st.st_dev, st.st_ino) == (dev, ino)


def _journal_prefix(logger: Any, method: str, event_dict: dict[str, Any]) -> dict[str, Any]:
    event_dict["_priority"] = _SYSLOG_PRIORITY.get(str(event_dict.get("level", "info")), 6)
    return event_dict


def _json_renderer(journal: bool) -> Any:
    render = structlog.processors.JSONRenderer(serializer=_dumps)

    def renderer(logger: Any, method: str, event_dict: dict[str, Any]) -> str:
        priority = event_dict.pop("_priority", None)
        line = render(logger, method, event_dict)
        return f"<{priority}>{line}" if journal and priority is not None else line

    return renderer


def choose_format(fmt: str, stream: IO[str]) -> str:
    """'auto' -> 'console' on a terminal, 'json' otherwise (journald, pipes, files)."""
    if fmt in ("json", "console"):
        return fmt
    if fmt != "auto":
        raise ValueError(f"unknown log format {fmt!r}")
    try:
        return "console" if stream.isatty() else "json"
    except (AttributeError, ValueError):
        return "json"


def setup_logging(level: str = "info", fmt: str = "auto", stream: IO[str] | None = None,
                  env: Mapping[str, str] | None = None) -> str:
    """Configure structlog (and the stdlib root logger for libraries). Returns the format used.

    Under systemd (stderr is $JOURNAL_STREAM) JSON lines carry a "<N>" syslog priority prefix
    that journald turns into the entry's priority."""
    if level not in LEVELS:
        raise ValueError(f"unknown log level {level!r}; one of {', '.join(LEVELS)}")
    stream = stream if stream is not None else sys.stderr
    chosen = choose_format(fmt, stream)
    shared: list[Any] = [
        structlog.contextvars.merge_contextvars,
        structlog.processors.add_log_level,
        structlog.processors.TimeStamper(fmt="iso", utc=True),
        structlog.processors.StackInfoRenderer(),
    ]
    if chosen == "json":
        journal = is_journal(stream, env)
        processors = shared + [
            structlog.processors.format_exc_info,
            _plain_values,
            *([_journal_prefix] if journal else []),
            _json_renderer(journal),
        ]
    else:
        processors = shared + [structlog.dev.ConsoleRenderer(colors=_colors(stream))]
    structlog.configure(
        processors=processors,
        wrapper_class=structlog.make_filtering_bound_logger(LEVELS[level]),
        logger_factory=structlog.PrintLoggerFactory(file=stream),
        cache_logger_on_first_use=False,
    )
    # Libraries (mavsdk, pymavlink, asyncio) log through the stdlib: same stream, same level,
    # warnings and up unless we are debugging.
    root = logging.getLogger()
    for h in list(root.handlers):
        if getattr(h, "_offboardd", False):
            root.removeHandler(h)
    handler = logging.StreamHandler(stream)
    handler._offboardd = True  # type: ignore[attr-defined]
    # the same renderer, so a library's line is JSON (or console) like ours, with its logger name
    foreign = [
        structlog.stdlib.add_log_level,
        structlog.stdlib.add_logger_name,
        structlog.processors.TimeStamper(fmt="iso", utc=True),
    ]
    handler.setFormatter(structlog.stdlib.ProcessorFormatter(
        processors=[structlog.stdlib.ProcessorFormatter.remove_processors_meta, *processors[len(shared):]],
        foreign_pre_chain=foreign,
    ))
    root.addHandler(handler)
    root.setLevel(max(LEVELS[level], logging.WARNING) if level != "debug" else logging.DEBUG)
    return chosen


def setup_from_config(log_cfg: Any, stream: IO[str] | None = None, env: Mapping[str, str] | None = None) -> str:
    """``setup_logging`` from a ``daemon.config.LogConfig``."""
    return setup_logging(log_cfg.level, log_cfg.format, stream, env)


def _colors(stream: IO[str]) -> bool:
    try:
        return stream.isatty()
    except (AttributeError, ValueError):
        return False


__all__ = ["setup_logging", "setup_from_config", "choose_format", "is_journal", "LEVELS"]
