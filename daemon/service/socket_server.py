"""The control socket: JSON lines over a Unix domain socket, no network listener.

Every request line gets exactly one reply line. A request that does not parse, or that the
daemon refuses, changes nothing. Lines are bounded (``limits.max_request_bytes``): a longer one
is answered with an error and the connection is closed (there is no way to find the next line
start without reading the rest). At most ``max_clients`` connections; when all are taken, the one
idle longest (at least ``EVICT_IDLE_S``) is told so and dropped to make room, else the newcomer
is told so and closed. A connection idle for ``IDLE_TIMEOUT_S`` (no complete line, or a reply it
does not read) is dropped: clients that connect and hang cannot lock the operator out.

The control task shares this event loop and must never wait behind request handling: the server
yields to the loop after every request (a flood on one connection is answered in order, one
request per loop turn), and logs rejected requests at a bounded rate per connection.

The socket flies the vehicle, so it is refused at start-up (``SocketRefused``, the daemon exits)
when the mode asked for lets other users in (world bits), when the path is taken by a file of
another user or by something that is not a socket, and when the socket created does not end up
with exactly the mode asked for and our own uid.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import socket
import stat
import time
from typing import Any

import structlog

from daemon import commands as C
from daemon import exitcodes

log = structlog.get_logger("offboardd.socket")

IDLE_TIMEOUT_S = 10.0  # no complete request (or unread replies) this long -> dropped; ctl needs < 1 s
EVICT_IDLE_S = 2.0  # when full, a client idle this long makes room for a new one
REJECT_LOGS_PER_S = 5  # per connection; the rest are counted and summed up when it closes


class SocketRefused(RuntimeError):
    """The control socket cannot be served safely; ``exit_code`` is the sysexits code to exit with."""

    def __init__(self, message: str, exit_code: int) -> None:
        super().__init__(message)
        self.exit_code = exit_code


class Server:
    def __init__(self, app: Any, path: str, mode: int, max_clients: int, idle_timeout_s: float = IDLE_TIMEOUT_S,
                 evict_idle_s: float = EVICT_IDLE_S) -> None:
        self.app = app
        self.path = path
        self.mode = mode
        self.max_clients = max_clients
        self.idle_timeout_s = idle_timeout_s
        self.evict_idle_s = evict_idle_s
        self.clients: dict[asyncio.Task, _Conn] = {}
        self._server: asyncio.AbstractServer | None = None
        self.requests = 0
        self.rejected = 0
        self.dropped_idle = 0

    async def start(self) -> None:
        if self.mode & 0o007 or not 0 <= self.mode <= 0o777:
            raise SocketRefused(f"control socket {self.path}: mode {self.mode:#o} gives other users access "
                                "(world bits); use 0o660 or stricter", exitcodes.CONFIG)
        _remove_stale(self.path)
        parent = os.path.dirname(self.path) or "."
        os.makedirs(parent, exist_ok=True)
        limit = self.app.cfg.limits.max_request_bytes + 2
        old = os.umask(0o777 & ~self.mode)  # no window in which the socket is wider than mode
        try:
            self._server = await asyncio.start_unix_server(self._client, path=self.path, limit=limit)
        finally:
            os.umask(old)
        os.chmod(self.path, self.mode)
        problem = _check_created(self.path, self.mode)
        if problem:
            await self.close()
            raise SocketRefused(f"control socket {self.path}: {problem}; refusing to serve it", exitcodes.CANTCREAT)
        log.info("socket_listening", path=self.path, mode=oct(self.mode))

    async def close(self) -> None:
        if self._server is not None:
            self._server.close()
            for t in list(self.clients):
                t.cancel()
            with contextlib.suppress(Exception):
                await asyncio.wait_for(self._server.wait_closed(), 0.3)
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.path)

    def _evict_idle(self, now: float) -> bool:
        """Drop the client idle longest (at least evict_idle_s) to make room; True if one was."""
        idle = [(c.idle_since, t) for t, c in self.clients.items() if now - c.idle_since >= self.evict_idle_s]
        if not idle:
            return False
        since, task = min(idle, key=lambda x: x[0])
        conn = self.clients.pop(task)
        conn.writer.write(C.encode_error(f"too many clients (max {self.max_clients}): this one was idle "
                                         f"{now - since:.1f} s and is dropped for a new one"))
        task.cancel()
        self.dropped_idle += 1
        log.warning("client_dropped", reason="idle, room for a new client", idle_s=round(now - since, 2))
        return True

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        task = asyncio.current_task()
        assert task is not None
        now = time.monotonic()
        if len(self.clients) >= self.max_clients and not self._evict_idle(now):
            writer.write(C.encode_error(f"too many clients (max {self.max_clients})"))
            with contextlib.suppress(Exception):
                async with asyncio.timeout(1.0):
                    await writer.drain()
            writer.close()
            return
        conn = _Conn(writer, now)
        self.clients[task] = conn
        try:
            while True:
                conn.idle_since = time.monotonic()
                try:
                    async with asyncio.timeout(self.idle_timeout_s):
                        line = await reader.readuntil(b"\n")
                except asyncio.IncompleteReadError as e:
                    if not e.partial.strip():
                        return
                    line = e.partial  # last line without a newline: still answered
                except asyncio.LimitOverrunError:
                    limit = self.app.cfg.limits.max_request_bytes
                    writer.write(C.encode_error(f"request longer than {limit} bytes; closing the connection"))
                    self.rejected += 1
                    log.warning("command_rejected", error="request too long", limit=limit)
                    await self._drain(writer)
                    return
                except TimeoutError:
                    self.dropped_idle += 1
                    writer.write(C.encode_error(f"no complete request for {self.idle_timeout_s:g} s; closing the connection"))
                    log.warning("client_dropped", reason="idle", idle_s=self.idle_timeout_s)
                    return
                conn.idle_since = float("inf")  # busy: not a candidate for eviction
                writer.write(self.answer(line, conn))
                if not await self._drain(writer):
                    self.dropped_idle += 1
                    log.warning("client_dropped", reason="replies not read", timeout_s=self.idle_timeout_s)
                    return
                if reader.at_eof():
                    return
                # Yield to the loop after every request: the control task must never wait
                # behind a flood (readuntil does not yield while lines are buffered).
                await asyncio.sleep(0)
        except (ConnectionError, asyncio.CancelledError):
            pass
        finally:
            if self.clients.get(task) is conn:
                del self.clients[task]
            if conn.suppressed:
                log.warning("command_rejected_suppressed", count=conn.suppressed,
                            why=f"more than {REJECT_LOGS_PER_S}/s on one connection")
            writer.close()

    async def _drain(self, writer: asyncio.StreamWriter) -> bool:
        """Wait for the reply to be taken; False if the client does not read it in time."""
        try:
            async with asyncio.timeout(self.idle_timeout_s):
                await writer.drain()
        except TimeoutError:
            return False
        return True

    def answer(self, line: bytes, conn: _Conn | None = None) -> bytes:
        """One request line -> one reply line (never raises)."""
        self.requests += 1
        cfg = self.app.cfg
        try:
            cmd = C.parse_request(line, cfg.limits, profiles=tuple(cfg.profiles), geofence=cfg.failsafe.geofence)
        except C.RequestError as e:
            self.rejected += 1
            if conn is None or conn.may_log(time.monotonic()):
                log.warning("command_rejected", error=str(e))
            return C.encode_error(e)
        try:
            ok, result = self.app.handle(cmd)
        except Exception as e:  # a bug in a handler must not kill the socket or the daemon
            log.exception("command_failed", command=C.command_name(cmd), error=repr(e))
            return C.encode_error(f"internal error: {e!r}")
        if not ok:
            self.rejected += 1
            if conn is None or conn.may_log(time.monotonic()):
                log.warning("command_rejected", command=C.command_name(cmd), error=str(result))
            return C.encode_error(str(result))
        if not isinstance(cmd, (C.Status, C.OutcomeQuery)):  # polled: not logged
            log.info("command", command=C.command_name(cmd), **{k: v for k, v in C.to_request(cmd).items() if k != "cmd"})
        return C.encode_ok(result)


class _Conn:
    """One client connection: its writer, since when it waits for a line, its log budget."""

    __slots__ = ("writer", "idle_since", "log_window", "logged", "suppressed")

    def __init__(self, writer: asyncio.StreamWriter, now: float) -> None:
        self.writer = writer
        self.idle_since = now  # inf while a request is being answered
        self.log_window = now
        self.logged = 0
        self.suppressed = 0

    def may_log(self, now: float) -> bool:
        """Rejections are logged at most REJECT_LOGS_PER_S per second (a flood must not
        become a flood of log lines, which costs the loop more than the answers)."""
        if now - self.log_window >= 1.0:
            self.log_window, self.logged = now, 0
        if self.logged < REJECT_LOGS_PER_S:
            self.logged += 1
            return True
        self.suppressed += 1
        return False


def _check_created(path: str, mode: int) -> str:
    """What is wrong with the socket just created at ``path`` ('' = nothing)."""
    try:
        st = os.lstat(path)
    except OSError as e:
        return f"cannot stat it after creating it: {e}"
    if not stat.S_ISSOCK(st.st_mode):
        return "is not a socket after creating it"
    if st.st_uid != os.geteuid():
        return f"owned by uid {st.st_uid}, not by the daemon (uid {os.geteuid()})"
    if stat.S_IMODE(st.st_mode) != mode:
        return f"has mode {stat.S_IMODE(st.st_mode):#o}, not the {mode:#o} asked for"
    return ""


def _remove_stale(path: str) -> None:
    """Remove a socket file left by a dead daemon of ours; refuse to start beside a live one, or
    when the path is another user's file or not a socket (those are left alone)."""
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return
    if not stat.S_ISSOCK(st.st_mode):
        raise SocketRefused(f"{path} exists and is not a socket", exitcodes.CANTCREAT)
    if st.st_uid != os.geteuid():
        raise SocketRefused(f"{path} is a socket owned by uid {st.st_uid}, not by the daemon (uid {os.geteuid()}); "
                            f"mode {stat.S_IMODE(st.st_mode):#o}", exitcodes.CANTCREAT)
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        s.settimeout(0.2)
        s.connect(path)
    except OSError:
        os.unlink(path)
        return
    finally:
        s.close()
    raise SocketRefused(f"another daemon is serving {path}", exitcodes.UNAVAILABLE)


async def serve(app: Any, path: str, mode: int, max_clients: int, idle_timeout_s: float = IDLE_TIMEOUT_S,
                evict_idle_s: float = EVICT_IDLE_S) -> Server:
    srv = Server(app, path, mode, max_clients, idle_timeout_s, evict_idle_s)
    await srv.start()
    return srv
