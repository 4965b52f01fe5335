"""Shared test fixtures."""


def pytest_terminal_summary(terminalreporter, exitstatus, config):  # noqa: ANN001 - pytest's hook
    """The px4 tier (tests/px4/) without PX4: one line saying how to get it."""
    import os

    from daemon.px4sitl.launcher import HOW_TO_GET, find_run_sh

    if find_run_sh() is None and os.environ.get("OFFBOARDD_REQUIRE_PX4", "") in ("", "0"):
        terminalreporter.write_line(f"px4 tier skipped: {HOW_TO_GET}")
