"""The control socket: JSON lines over a Unix domain socket, no network listener.

Every request line gets exactly one reply line. A request that does not parse, or that the
daemon refuses, changes nothing. Lines are bounded (``limits.max_request_bytes``): a longer one
is answered with an error and the connection is closed (there is no way to find the next line
start without reading the rest). At most ``max_clients`` connections; one more is told so and
closed.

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
from typing import Any

import structlog

from daemon import commands as C
from daemon import exitcodes

log = structlog.get_logger("offboardd.socket")


class SocketRefused(RuntimeError):
    """The control socket cannot be served safely; ``exit_code`` is the sysexits code to exit with."""

    def __init__(self, message: str, exit_code: int) -> None:
        super().__init__(message)
        self.exit_code = exit_code


class Server:
    def __init__(self, app: Any, path: str, mode: int, max_clients: int) -> None:
        self.app = app
        self.path = path
        self.mode = mode
        self.max_clients = max_clients
        self.clients: set[asyncio.Task] = set()
        self._server: asyncio.AbstractServer | None = None
        self.requests = 0
        self.rejected = 0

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

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        task = asyncio.current_task()
        if len(self.clients) >= self.max_clients:
            writer.write(C.encode_error(f"too many clients (max {self.max_clients})"))
            with contextlib.suppress(Exception):
                await writer.drain()
            writer.close()
            return
        assert task is not None
        self.clients.add(task)
        try:
            while True:
                try:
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
                    await writer.drain()
                    return
                writer.write(self.answer(line))
                await writer.drain()
                if reader.at_eof():
                    return
        except (ConnectionError, asyncio.CancelledError):
            pass
        finally:
            self.clients.discard(task)
            writer.close()

    def answer(self, line: bytes) -> bytes:
        """One request line -> one reply line (never raises)."""
        self.requests += 1
        cfg = self.app.cfg
        try:
            cmd = C.parse_request(line, cfg.limits, profiles=tuple(cfg.profiles), geofence=cfg.failsafe.geofence)
        except C.RequestError as e:
            self.rejected += 1
            log.warning("command_rejected", error=str(e))
            return C.encode_error(e)
        try:
            ok, result = self.app.handle(cmd)
        except Exception as e:  # a bug in a handler must not kill the socket or the daemon
            log.exception("command_failed", command=C.command_name(cmd), error=repr(e))
            return C.encode_error(f"internal error: {e!r}")
        if not ok:
            self.rejected += 1
            log.warning("command_rejected", command=C.command_name(cmd), error=str(result))
            return C.encode_error(str(result))
        if not isinstance(cmd, C.Status):
            log.info("command", command=C.command_name(cmd), **{k: v for k, v in C.to_request(cmd).items() if k != "cmd"})
        return C.encode_ok(result)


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


async def serve(app: Any, path: str, mode: int, max_clients: int) -> Server:
    srv = Server(app, path, mode, max_clients)
    await srv.start()
    return srv
