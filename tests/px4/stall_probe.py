"""``offboardd run`` whose event loop can be stalled from outside: SIGUSR1 blocks the loop for
``$OFFBOARDD_STALL_S`` seconds (default 0.6) with ``time.sleep``, as a blocking call or a bug in a
coroutine would. Everything else is the real daemon (``python -m tests.px4.stall_probe run ...``)."""

from __future__ import annotations

import asyncio
import os
import signal
import sys
import time

from daemon import cli
from daemon.service.app import App

_run = App.run


async def _run_with_stall_handler(self: App, *a: object, **kw: object) -> int:
    stall_s = float(os.environ.get("OFFBOARDD_STALL_S", "0.6"))
    asyncio.get_running_loop().add_signal_handler(signal.SIGUSR1, time.sleep, stall_s)
    return await _run(self, *a, **kw)


App.run = _run_with_stall_handler  # type: ignore[method-assign]

if __name__ == "__main__":
    sys.exit(cli.main(sys.argv[1:]))
