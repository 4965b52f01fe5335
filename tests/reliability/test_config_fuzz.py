"""Fuzzed config files: ``load_config`` and ``check-config`` never traceback, and a running
daemon never applies a file that ``load_config`` rejects (SIGHUP reload).

tests/config already fuzzes free-form trees and text; these start from the shipped example
(every key) and break one thing at a time the way an operator's edit would: a leaf replaced by
a hostile value (NaN, inf, negative, huge, wrong type, deep nesting), a key misspelt, an alias
bomb appended, the file cut short. A file that loads must hold only finite numbers.
"""

from __future__ import annotations

import asyncio
import contextlib
import io
import math
import os
import signal
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from daemon import config_cli, exitcodes
from daemon.config import Config, ConfigError, as_dict, load_config
from daemon.service.app import App
from daemon.sim.testing import free_udp_port

pytestmark = pytest.mark.timeout(200)

EXAMPLE = Path(__file__).resolve().parents[2] / "config" / "offboardd.yaml"
BASE: dict[str, Any] = yaml.safe_load(EXAMPLE.read_text())


def _leaf_paths(d: Any, prefix: tuple = ()) -> list[tuple]:
    out = []
    if isinstance(d, dict):
        for k, v in d.items():
            out += _leaf_paths(v, prefix + (k,)) or [prefix + (k,)]
    elif isinstance(d, list):
        for i, v in enumerate(d):
            out += _leaf_paths(v, prefix + (i,)) or [prefix + (i,)]
    else:
        return [prefix]
    return out


LEAVES = [p for p in _leaf_paths(BASE) if p]
hostile = st.one_of(
    st.sampled_from([math.nan, math.inf, -math.inf, -1, 0, -0.0, 1e308, -1e308, 10 ** 30, True, None, "", "nan", ".inf",
                     "0o777", "1e999", [], {}, [1, 2, 3], {"x": 1}, "\u202e", "a" * 5000]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(),
    st.text(max_size=20),
    st.recursive(st.integers(), lambda c: st.lists(c, max_size=2) | st.dictionaries(st.text(max_size=3), c, max_size=2), max_leaves=40),
)


def _set(d: Any, path: tuple, value: Any) -> None:
    for k in path[:-1]:
        d = d[k]
    d[path[-1]] = value


def _deep(n: int) -> Any:
    v: Any = 1
    for _ in range(n):
        v = {"a": v}
    return v


@st.composite
def fuzzed_files(draw: Any) -> str:
    data = yaml.safe_load(EXAMPLE.read_text())
    kind = draw(st.sampled_from(["leaf", "leaf", "leaf", "unknown_key", "deep", "bomb", "truncate", "two"]))
    if kind in ("leaf", "two"):
        for _ in range(1 if kind == "leaf" else 2):
            _set(data, draw(st.sampled_from(LEAVES)), draw(hostile))
    elif kind == "unknown_key":
        section = draw(st.sampled_from(sorted(data)))
        key = draw(st.sampled_from(["rate_hz ", "Rate_hz", "link_lost", "x", "profile_", "gains"]))
        if isinstance(data[section], dict):
            data[section][key] = 1.0
        else:
            data[key] = 1.0
    elif kind == "deep":
        _set(data, draw(st.sampled_from(LEAVES)), _deep(draw(st.integers(10, 400))))
    text = yaml.safe_dump(data, sort_keys=False, allow_unicode=True)
    if kind == "bomb":
        text += 'x0: &a0 ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]\n'
        for i in range(1, 12):
            text += f"x{i}: &a{i} [" + ",".join([f"*a{i - 1}"] * 9) + "]\n"
    if kind == "truncate":
        text = text[: draw(st.integers(0, len(text)))]
    return text


def _numbers(v: Any) -> list[float]:
    if isinstance(v, bool):
        return []
    if isinstance(v, (int, float)):
        return [float(v)]
    if isinstance(v, dict):
        return [x for y in v.values() for x in _numbers(y)]
    if isinstance(v, (list, tuple)):
        return [x for y in v for x in _numbers(y)]
    return []


def _check_config(path: str) -> tuple[Config | None, str]:
    """load_config and check-config agree; neither raises anything but ConfigError."""
    try:
        cfg: Config | None = load_config(path)
        err = ""
    except ConfigError as e:
        cfg, err = None, str(e)
        assert err.startswith(path + ":"), err
    out, errs = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(errs):
        parser = __import__("argparse").ArgumentParser()
        config_cli.add_arguments(parser)
        rc = config_cli.main(parser.parse_args([path, "-q"]))
    assert "Traceback" not in out.getvalue() + errs.getvalue()
    assert rc == (exitcodes.CONFIG if cfg is None else 0), (rc, err, errs.getvalue()[-300:])
    if cfg is not None:
        bad = [x for x in _numbers(as_dict(cfg)) if not math.isfinite(x)]
        assert not bad, f"accepted non-finite values {bad}"
    return cfg, err


@settings(max_examples=200, deadline=None, database=None, suppress_health_check=list(HealthCheck))
@given(text=fuzzed_files())
def test_fuzzed_example_config_is_valid_or_a_named_error(tmp_path_factory, text):
    path = str(tmp_path_factory.mktemp("cfg") / "offboardd.yaml")
    Path(path).write_text(text)
    _check_config(path)


def test_sighup_reload_of_fuzzed_files_never_applies_a_bad_one(tmp_path):
    """A running daemon (no vehicle) re-reads fuzzed files on SIGHUP: a rejected file leaves
    the config, the gains and the failsafe limits exactly as they were; a good one applies."""
    path = str(tmp_path / "offboardd.yaml")
    Path(path).write_text(EXAMPLE.read_text())
    texts: list[str] = []

    @settings(max_examples=60, deadline=None, database=None, suppress_health_check=list(HealthCheck))
    @given(text=fuzzed_files())
    def collect(text: str) -> None:
        texts.append(text)

    collect()

    async def main() -> tuple[int, int]:
        cfg = load_config(path).with_overrides(url=f"udpin://127.0.0.1:{free_udp_port()}")
        app = App(cfg, path, socket_path=str(tmp_path / "s.sock"), env={}, overrides={"url": cfg.connection.url})
        calls = [0]
        real_reload = app.reload

        def counted_reload() -> None:  # the SIGHUP handler App.run installs is this attribute
            real_reload()
            calls[0] += 1

        app.reload = counted_reload  # type: ignore[method-assign]
        task = asyncio.create_task(app.run())
        rejected = applied = 0
        try:
            await asyncio.sleep(0.5)
            for text in texts:
                Path(path).write_text(text)
                before = (app.cfg, app.controller.params, app.sv.limits, app.profile)
                n = calls[0]
                os.kill(os.getpid(), signal.SIGHUP)  # the daemon's own handler, on this loop
                for _ in range(500):
                    await asyncio.sleep(0.01)
                    if calls[0] > n:
                        break
                assert calls[0] == n + 1, "SIGHUP not handled"
                for _ in range(1000):  # the file is parsed in a worker thread, then applied on the loop
                    if app.reloads_done >= calls[0]:
                        break
                    await asyncio.sleep(0.01)
                assert app.reloads_done == calls[0], "reload not finished"
                try:
                    new = load_config(path)
                except ConfigError:
                    assert (app.cfg, app.controller.params, app.sv.limits, app.profile) == before
                    assert app.cfg is before[0]
                    rejected += 1
                else:
                    assert app.cfg is not before[0], "a valid file was not applied"
                    assert app.cfg.failsafe == new.failsafe and app.cfg.control == new.control
                    applied += 1
                assert not task.done(), task
        finally:
            app.request_stop()
            await asyncio.wait_for(task, 10.0)
        return rejected, applied

    rejected, applied = asyncio.run(main())
    print(f"reload_fuzz rejected={rejected} applied={applied}")
    assert rejected > 20
