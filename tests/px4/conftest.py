"""The ``px4`` tier: tests that fly a REAL PX4 SITL (SIH quadrotor, ``../shared/px4-sitl``).

Fixture ``px4`` -> ``daemon.px4sitl.launcher.Px4Sitl``, disarmed on the ground and armable
(PX4's own ``commander check``), with ``.truth`` (ground truth on PX4's clock), ``.shell()``,
``.param_set/param_get``, ``.ports``, ``.instance``, ``.workdir``, ``.log_tail()``.

One PX4 per test process (session scope: one per xdist worker), reused while it is clean;
restarted when a test left it dirty: armed, off the ground, moving, a parameter changed
(``param_set`` marks it), ``mark_dirty(reason)`` called (e.g. the battery drained), a failed test,
or PX4 no longer armable. Boot parameters: ``DEFAULT_PARAMS`` (COM_OBL_RC_ACT=5, so PX4 holds
when our setpoints stop); a test that needs PX4's own default sets it with ``param_set``.

Fixture ``daemon`` -> a factory: ``daemon(config="", url=None)`` starts ``offboardd run`` as a
subprocess against the test's PX4 (``daemon.px4sitl.daemon_run.run_daemon``) with its socket
and log in the test's tmp dir; every daemon it started is killed at the end.

Where PX4 is absent the tier is left out (deselected) and the run ends with the one line
``px4 tier skipped: <launcher.HOW_TO_GET>`` (tests/conftest.py); with ``OFFBOARDD_REQUIRE_PX4=1``
(``.ci/run`` sets it) an absent PX4 is an error instead, so CI cannot pass without the tier.
A failed test stops its PX4 and keeps PX4's working dir in the test's ``tmp_path`` (pytest's
basetemp when the test has none), which outlives the run's temp dir: the report names the path
and shows the log tail. A PX4 that fails to start keeps its dir in the basetemp, named in the error.
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path
from typing import Any, Callable, Iterator

import pytest

from daemon.px4sitl.daemon_run import DaemonRun, run_daemon
from daemon.px4sitl.launcher import HOW_TO_GET, Px4Sitl, find_run_sh
from daemon.px4sitl.pool import Px4Pool

REQUIRE_ENV = "OFFBOARDD_REQUIRE_PX4"
DEFAULT_PARAMS: dict[str, float | int] = {"COM_OBL_RC_ACT": 5}


def px4_required() -> bool:
    return os.environ.get(REQUIRE_ENV, "") not in ("", "0")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    here = Path(__file__).parent
    tier = [item for item in items if here in Path(str(item.fspath)).parents]
    for item in tier:
        item.add_marker(pytest.mark.px4)
    # Without PX4 the tier is left out as a whole; tests/conftest.py prints the one line saying
    # how to get PX4 (a skip per test would print it once per test file).
    if tier and find_run_sh() is None and not px4_required():
        items[:] = [item for item in items if item not in tier]
        config.hook.pytest_deselected(items=tier)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[Any]) -> Iterator[None]:
    outcome = yield
    rep = outcome.get_result()
    px4: Px4Sitl | None = getattr(item, "_px4", None)
    if px4 is None or not rep.failed:
        return
    # Drop the instance (it may be in any state now) and keep its working dir (log, ULog) where
    # the person reading this finds it after the run: the run's temp dir is emptied at its end.
    px4.mark_dirty(f"test failed: {item.nodeid}")
    dest = item.funcargs.get("tmp_path") if hasattr(item, "funcargs") else None
    if dest is None:
        dest = item.config._tmp_path_factory.getbasetemp()
    px4.keep(Path(dest))
    rep.sections.append((f"PX4 SITL instance {px4.instance}",
                         f"log kept: {px4.log_path} (working dir {px4.workdir})\n{px4.log_tail(60)}"))


@pytest.fixture(scope="session")
def _px4_pool(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Px4Pool]:
    pool = Px4Pool(DEFAULT_PARAMS, keep_in=tmp_path_factory.getbasetemp())
    yield pool
    pool.close()


@pytest.fixture
def px4(request: pytest.FixtureRequest, _px4_pool: Px4Pool) -> Iterator[Px4Sitl]:
    if find_run_sh() is None:
        if px4_required():
            pytest.fail(f"{REQUIRE_ENV} is set but {HOW_TO_GET}", pytrace=False)
        pytest.skip(HOW_TO_GET)  # (normally left out at collection already)
    px4 = _px4_pool.get()
    request.node._px4 = px4
    yield px4
    request.node._px4 = None


@pytest.fixture(autouse=True)
def _no_second_autopilot(tmp_path: Path) -> Iterator[None]:
    """No daemon of a px4 test may have heard a second autopilot with its vehicle's system id:
    that is another process's PX4 or simulator on this instance's ports (CI once lost two tests
    to a simulator streaming to 14540), not the behaviour under test; say so plainly."""
    yield
    for log in sorted(tmp_path.rglob("*.log")):
        with contextlib.suppress(OSError):
            if b"two_autopilots_on_link" in log.read_bytes():
                pytest.fail(f"{log}: the daemon heard a second autopilot with its vehicle's system id on "
                            f"this PX4 instance's port: cross-talk from another process (a PX4 or a sim "
                            f"sending to 14540+N), see two_autopilots_on_link in that log", pytrace=False)


@pytest.fixture
def daemon(px4: Px4Sitl, tmp_path: Path) -> Iterator[Callable[..., DaemonRun]]:
    """``daemon(config="", url=None, name="daemon")`` -> a started ``offboardd run`` (not yet
    waited for: call ``.wait_ready()``)."""
    stack = contextlib.ExitStack()
    count = [0]

    def start(config: str = "", url: str | None = None, name: str | None = None, **kw: Any) -> DaemonRun:
        count[0] += 1
        return stack.enter_context(run_daemon(px4, tmp_path, config, url=url, name=name or f"daemon{count[0]}", **kw))

    with stack:
        yield start

