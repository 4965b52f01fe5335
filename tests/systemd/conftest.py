"""Fixtures of the real-systemd tier (tests/systemd/test_real_*.py): containers, not mocks.

- ``installed`` (session): root file system, wheelhouse and /opt/offboardd (tests/systemd/
  nspawn.py; all cached under /var/cache/offboardd-tests and built under a file lock, so the
  xdist workers share one build). Skips with one line only where no container can boot here.
- ``box`` (module): a booted container with the README's install lines run in it.
- In CI (CI=true) a skip of this tier is an error: the tier must run there.
- A failing test of this tier carries the container's journal in its report.
"""

from __future__ import annotations

import os

import pytest

from tests.systemd import nspawn
from tests.systemd.realsys import Box, boot_box

TIER_PREFIX = "test_real_"


def _in_tier(path: object) -> bool:
    return os.path.basename(str(path)).startswith(TIER_PREFIX)


@pytest.fixture(scope="session")
def installed(tmp_path_factory):
    why = nspawn.why_unavailable()
    if why:
        pytest.skip(f"real systemd tier: {why}")
    root = nspawn.rootfs()
    wheels = nspawn.wheelhouse(root)
    src = nspawn.copy_source(tmp_path_factory.mktemp("src"))
    inst = nspawn.install_stage_a(root, wheels, src, tmp_path_factory.mktemp("nspawn-install"))
    yield inst
    inst.release()


@pytest.fixture(scope="module")
def box(installed, tmp_path_factory):
    b = boot_box(installed, tmp_path_factory.mktemp("nspawn-box"))
    try:
        b.install()
        yield b
    finally:
        b.c.stop()


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    rep = outcome.get_result()
    if not _in_tier(item.fspath):
        return
    if rep.skipped and os.environ.get("CI") == "true" and not hasattr(rep, "wasxfail"):
        reason = rep.longrepr[2] if isinstance(rep.longrepr, tuple) else str(rep.longrepr)
        rep.outcome = "failed"
        rep.longrepr = f"CI=true: the real-systemd tier must run in CI, but it skipped: {reason}"
        return
    if rep.failed and call.when in ("setup", "call"):
        for value in list(getattr(item, "funcargs", {}).values()):
            b = value if isinstance(value, Box) else getattr(value, "box", None)
            if isinstance(b, Box) and b.c.leader:
                try:
                    rep.sections.append(("container journal (last 200 lines)", b.journal_tail(200)))
                except Exception as e:  # a dead container: say so instead of hiding the failure
                    rep.sections.append(("container journal", f"unavailable: {e!r}\n{b.c.console_tail()}"))
                break


@pytest.hookimpl(hookwrapper=True)
def pytest_make_collect_report(collector):
    outcome = yield
    rep = outcome.get_result()
    if rep.skipped and _in_tier(collector.fspath) and os.environ.get("CI") == "true":
        rep.outcome = "failed"
        rep.longrepr = f"CI=true: the real-systemd tier must run in CI, but {collector.nodeid} skipped at collection"


def pytest_sessionfinish(session, exitstatus):
    nspawn.stop_all()  # a container left by an interrupted run (KeyboardInterrupt, timeout)
