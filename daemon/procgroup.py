"""Stop a child started with ``start_new_session=True`` (the simulator, PX4 SITL, a daemon under
test) together with everything it started: its whole process group."""

from __future__ import annotations

import os
import signal
import subprocess


def stop_group(proc: subprocess.Popen[bytes], term_timeout_s: float = 5.0) -> None:
    """SIGTERM the group and wait up to ``term_timeout_s`` for the leader; then SIGKILL whatever
    is left in the group (a grandchild that ignored the TERM), reap the leader and close its
    stdout pipe. Bounded; safe to call on a process that has already exited."""
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGTERM)
        except ProcessLookupError:
            pass
        try:
            proc.wait(timeout=term_timeout_s)
        except subprocess.TimeoutExpired:
            pass
    try:
        os.killpg(proc.pid, signal.SIGKILL)  # anything left in the group
    except (ProcessLookupError, PermissionError):
        pass
    try:
        proc.wait(timeout=5.0)
    except subprocess.TimeoutExpired:
        pass
    if proc.stdout:
        proc.stdout.close()
