"""Wake the event loop at an absolute ``time.monotonic()`` deadline, to tens of microseconds.

asyncio cannot do this by itself: its epoll selector rounds every timeout *up* to a whole
millisecond, so ``asyncio.sleep`` to a deadline wakes 0-1 ms late by construction (p50 ~0.8 ms
measured at every loop rate). A Linux timerfd armed with the absolute CLOCK_MONOTONIC deadline
(the clock ``time.monotonic()`` reads) becomes readable at the deadline itself, and epoll wakes
on it like on any socket: no busy wait, no thread, no drift.

Python 3.11 has no ``os.timerfd_create`` (3.13 does), so libc is called through ctypes. Where
that is not available (not Linux) the fallback sleeps to ~2 ms before the deadline and finishes
with a blocking ``time.sleep``: the loop is held for at most that, the GIL is released, and
MAVSDK's callback thread keeps storing samples meanwhile.
"""

from __future__ import annotations

import asyncio
import ctypes
import ctypes.util
import os
import time

CLOCK_MONOTONIC = 1
TFD_NONBLOCK = 0o4000
TFD_CLOEXEC = 0o2000000
TFD_TIMER_ABSTIME = 1
FALLBACK_FINISH_S = 0.002


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


class _Itimerspec(ctypes.Structure):
    _fields_ = [("it_interval", _Timespec), ("it_value", _Timespec)]


def _libc() -> ctypes.CDLL | None:
    if not hasattr(os, "uname") or os.uname().sysname != "Linux":
        return None
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        libc.timerfd_create.argtypes = [ctypes.c_int, ctypes.c_int]
        libc.timerfd_settime.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.POINTER(_Itimerspec), ctypes.c_void_p]
        return libc
    except (OSError, AttributeError):
        return None


class DeadlineTimer:
    """One per event loop; ``await sleep_until(t)`` wakes at ``time.monotonic() >= t``."""

    def __init__(self, use_timerfd: bool = True) -> None:
        self._libc = _libc() if use_timerfd else None
        self._fd = -1
        self._loop: asyncio.AbstractEventLoop | None = None
        self._fut: asyncio.Future[None] | None = None
        self._spec = _Itimerspec()  # reused: one ctypes call per tick, no allocation
        self._spec_ref = ctypes.byref(self._spec)
        if self._libc is not None:
            fd = self._libc.timerfd_create(CLOCK_MONOTONIC, TFD_NONBLOCK | TFD_CLOEXEC)
            if fd >= 0:
                self._fd = fd
        # check once that CLOCK_MONOTONIC is the clock time.monotonic() reads (it is on Linux)
        if self._fd >= 0 and time.get_clock_info("monotonic").implementation != "clock_gettime(CLOCK_MONOTONIC)":
            self.close()

    @property
    def precise(self) -> bool:
        return self._fd >= 0

    def close(self) -> None:
        if self._fd >= 0:
            if self._loop is not None and not self._loop.is_closed():
                self._loop.remove_reader(self._fd)
            os.close(self._fd)
            self._fd = -1
        self._loop = None

    def _arm(self, t_mono: float) -> None:
        assert self._libc is not None
        value = self._spec.it_value
        sec = int(t_mono)
        value.tv_sec = sec
        value.tv_nsec = max(1, int((t_mono - sec) * 1e9))  # 0/0 would disarm the timer
        if self._libc.timerfd_settime(self._fd, TFD_TIMER_ABSTIME, self._spec_ref, None) != 0:
            raise OSError(ctypes.get_errno(), "timerfd_settime failed")

    def _readable(self) -> None:
        try:
            os.read(self._fd, 8)
        except BlockingIOError:
            return  # re-armed after it fired: the new deadline has not come yet
        fut, self._fut = self._fut, None
        if fut is not None and not fut.done():
            fut.set_result(None)

    def wake(self) -> None:
        """End the pending ``sleep_until`` now (event-loop thread; from another thread through
        ``loop.call_soon_threadsafe``). A wake with no sleep pending does nothing."""
        fut, self._fut = self._fut, None
        if fut is not None and not fut.done():
            fut.set_result(None)

    async def sleep_until(self, t_mono: float) -> None:
        if time.monotonic() >= t_mono:
            return
        if self._fd < 0:
            await self._fallback(t_mono)
            return
        loop = asyncio.get_running_loop()
        if self._loop is not loop:
            if self._loop is not None and not self._loop.is_closed():
                self._loop.remove_reader(self._fd)
            loop.add_reader(self._fd, self._readable)
            self._loop = loop
        fut: asyncio.Future[None] = loop.create_future()
        self._fut = fut
        self._arm(t_mono)
        try:
            await fut
        finally:
            if self._fut is fut:
                self._fut = None

    async def _fallback(self, t_mono: float) -> None:
        loop = asyncio.get_running_loop()
        fut: asyncio.Future[None] = loop.create_future()
        self._fut = fut
        coarse = max(0.0, t_mono - time.monotonic() - FALLBACK_FINISH_S)
        handle = loop.call_later(coarse, lambda: fut.done() or fut.set_result(None))
        try:
            await fut
        finally:
            handle.cancel()
            woken = self._fut is None  # wake() took the future
            if self._fut is fut:
                self._fut = None
        rest = t_mono - time.monotonic()
        if rest > 0 and not woken:
            time.sleep(rest)
