"""Shared test set-up: a per-run temp dir that must be empty when the run ends.

Everything the tests, the simulators and the daemons they start put under the temp dir goes
into one fresh directory per pytest run (``TMPDIR`` and ``tempfile.tempdir`` point at it, so
child processes inherit it; each xdist worker has its own subdirectory). When the run ends, the controller process (the only one under
xdist, after every worker has finished) checks that nothing is left in it: a leftover is a
test or a helper that does not clean up, and fails the run, naming the files. pytest's own
``tmp_path`` base stays where pytest puts it (outside this directory: pytest manages and
prunes it itself). Other engineers' runs on the same machine have their own directories, so
they can neither make this check fail nor be deleted by it.

MAVSDK (the C++ library under every Vehicle, in-process or in an ``offboardd run`` process)
makes a ``mavsdk-component-metadata-*`` cache directory in the temp dir for each instance and
never removes it; the autouse fixture below removes the ones a test's MAVSDK instances made,
after the test (its own worker's directory only, so a neighbour's live instance is not touched).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator

import pytest
from hypothesis import Phase, settings

# bench/mutants.py runs the tests with --hypothesis-profile=mutants: a property that fails is
# reported as failed at once, without shrinking its example (minutes, in a live flight)
settings.register_profile("mutants", phases=[Phase.explicit, Phase.reuse, Phase.generate])

_RUN_DIR_ENV = "OFFBOARDD_TEST_RUN_TMP"  # set by the controller, inherited by the xdist workers
_LEFTOVERS_KEY = pytest.StashKey[list]()


def _is_worker(config: pytest.Config) -> bool:
    return hasattr(config, "workerinput")


@pytest.hookimpl(trylast=True)  # after pytest's tmpdir plugin has set up its factory
def pytest_configure(config: pytest.Config) -> None:
    if _is_worker(config):
        run_dir = os.environ.get(_RUN_DIR_ENV)
        if run_dir:  # the controller made it: a subdirectory of it for this worker
            mine = os.path.join(run_dir, config.workerinput["workerid"])
            os.makedirs(mine, exist_ok=True)
            os.environ["TMPDIR"] = mine
            tempfile.tempdir = mine
        return
    # pytest's basetemp first, while the temp dir is still the usual one: tmp_path stays out
    # of the run dir (and xdist gives each worker a subdirectory of this basetemp)
    factory = getattr(config, "_tmp_path_factory", None)
    if factory is not None:
        factory.getbasetemp()
    production_priority()
    _remove_dirs_of_dead_runs(tempfile.gettempdir())
    run_dir = tempfile.mkdtemp(prefix="offboardd-run-")
    with open(os.path.join(run_dir, _OWNER), "w") as f:  # for the next run's clean-up of killed runs
        f.write(str(os.getpid()))
    os.environ[_RUN_DIR_ENV] = run_dir
    os.environ["TMPDIR"] = run_dir
    tempfile.tempdir = run_dir
    config.stash[_LEFTOVERS_KEY] = []


NICE = -5  # systemd/offboardd.service: Nice=-5


def production_priority() -> None:
    """Run at the daemon's production priority (the unit's Nice=-5), inherited by the xdist
    workers, the daemons and the simulated vehicles they start. On this shared host other
    people's jobs run at 0: a daemon at 0 beside them gets starved for longer than its own
    staleness bounds (0.3 s) and fails safe for the host's sake, not the fault's. (The simulated
    vehicle stands for an autopilot on its own processor: it should not starve either.) Only
    where allowed (root); OFFBOARDD_TEST_NICE=0 turns it off."""
    want = int(os.environ.get("OFFBOARDD_TEST_NICE", NICE))
    now = os.nice(0)
    if want < now:
        with contextlib.suppress(OSError):
            os.nice(want - now)


_OWNER = ".owner-pid"


def _remove_dirs_of_dead_runs(base: str) -> None:
    """A run that was killed (timeout, Ctrl-C twice) never got to its session finish: its
    directory stays. The next run removes those whose owning process is gone (never one of a
    run that is still going: other people's concurrent runs on this machine)."""
    for name in os.listdir(base):
        d = os.path.join(base, name)
        if not name.startswith("offboardd-run-"):
            continue
        try:
            with open(os.path.join(d, _OWNER)) as f:
                pid = int(f.read().strip())
        except (OSError, ValueError):
            continue  # not ours to judge
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            shutil.rmtree(d, ignore_errors=True)
        except PermissionError:
            pass  # alive (someone else's)


def _listing(root: str, limit: int = 40) -> list[str]:
    out = []
    for dirpath, dirnames, filenames in os.walk(root):
        for name in sorted(dirnames + filenames):
            rel = os.path.relpath(os.path.join(dirpath, name), root)
            if rel != _OWNER:
                out.append(rel)
    return sorted(out)[:limit]


_MAVSDK_CACHE = "mavsdk-component-metadata-"


@pytest.fixture(autouse=True)
def _remove_mavsdk_caches() -> Iterator[None]:
    here = tempfile.gettempdir()
    before = set(os.listdir(here))
    yield
    for name in set(os.listdir(here)) - before:
        if name.startswith(_MAVSDK_CACHE):
            shutil.rmtree(os.path.join(here, name), ignore_errors=True)


@pytest.hookimpl(tryfirst=True)
def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    config = session.config
    if _is_worker(config):  # its subdirectory goes if empty; if not, the controller reports it
        if os.environ.get(_RUN_DIR_ENV):
            with contextlib.suppress(OSError):
                os.rmdir(tempfile.gettempdir())
        return
    if _LEFTOVERS_KEY not in config.stash:
        return
    run_dir = os.environ.get(_RUN_DIR_ENV, "")
    if not run_dir or not os.path.isdir(run_dir):
        return
    left = _listing(run_dir)
    if left:
        config.stash[_LEFTOVERS_KEY] = left
        if session.exitstatus == pytest.ExitCode.OK:
            session.exitstatus = pytest.ExitCode.TESTS_FAILED
    shutil.rmtree(run_dir, ignore_errors=True)  # reported above; do not leave it to the next run


def pytest_terminal_summary(terminalreporter, exitstatus: int, config: pytest.Config) -> None:
    from daemon.px4sitl.launcher import HOW_TO_GET, find_run_sh

    # the px4 tier (tests/px4/) without PX4: one line saying how to get it
    if find_run_sh() is None and os.environ.get("OFFBOARDD_REQUIRE_PX4", "") in ("", "0"):
        terminalreporter.write_line(f"px4 tier skipped: {HOW_TO_GET}")
    left = config.stash.get(_LEFTOVERS_KEY, None)
    if left:
        terminalreporter.section("files left behind in the temp dir", sep="=", red=True, bold=True)
        terminalreporter.write_line("FAILED: the run left these under its temp dir (a test or helper does not clean up):")
        for name in left:
            terminalreporter.write_line(f"  {name}")
