"""The control socket against the real App (no vehicle connected): every request answered,
bad requests change nothing, bounded lines, many clients."""

from __future__ import annotations

import asyncio
import json
import os
import stat
import tempfile

import pytest

from daemon.config import loads
from daemon.service import supervisor as S
from daemon.service.app import App
from daemon.service.socket_server import serve

pytestmark = pytest.mark.timeout(60)


async def _client(path):
    return await asyncio.open_unix_connection(path, limit=1 << 22)


async def _req(path, line: bytes):
    r, w = await _client(path)
    w.write(line)
    await w.drain()
    rep = await asyncio.wait_for(r.readline(), 5.0)
    w.close()
    return json.loads(rep)


def _app(tmp, text=""):
    cfg = loads("limits:\n  max_request_bytes: 2048\nsocket:\n  max_clients: 4\n" + text, "t.yaml")
    return App(cfg, None, socket_path=os.path.join(tmp, "s.sock"), env={})


def test_requests_answered_and_bad_ones_change_nothing():
    async def main():
        with tempfile.TemporaryDirectory() as tmp:
            app = _app(tmp)
            srv = await serve(app, app.socket_path, 0o660, 4)
            try:
                assert stat.S_IMODE(os.stat(app.socket_path).st_mode) == 0o660
                rep = await _req(app.socket_path, b'{"cmd": "status"}\n')
                assert rep["ok"] and rep["state"]["state"] == "disconnected"
                before = app.sv
                for bad, word in [
                    (b"not json\n", "malformed JSON"),
                    (b'{"cmd": "fly"}\n', "unknown command"),
                    (b'{"cmd": "goto", "n": 1, "e": 2}\n', "'d'"),
                    (b'{"cmd": "goto", "n": 1, "e": 2, "d": NaN}\n', "non-finite"),
                    (b'{"cmd": "velocity", "vn": 99, "ve": 0, "vd": 0}\n', "vn"),
                    (b'[1, 2]\n', "JSON object"),
                    (b'{"cmd": "engage", "mode": "OFFBOARD"}\n', "no vehicle"),
                    (b'{"cmd": "goto", "n": 1, "e": 2, "d": -3}\n', "not engaged"),
                    (b'{"cmd": "release"}\n', "not engaged"),
                    (b'{"cmd": "hold"}\n', "no vehicle"),
                    (b'{"cmd": "profile", "name": "nope"}\n', "profile"),
                ]:
                    rep = await _req(app.socket_path, bad)
                    assert rep["ok"] is False and word in rep["error"], (bad, rep)
                    assert app.sv == before and app.source is None and app.profile == "sim"
                rep = await _req(app.socket_path, b'{"cmd": "profile", "name": "sitl_sih_quadx"}\n')
                assert rep["ok"] and app.profile == "sitl_sih_quadx"
                # several requests on one connection, each answered in order
                r, w = await _client(app.socket_path)
                w.write(b'{"cmd": "status"}\n{"cmd": "bogus"}\n{"cmd": "status"}\n')
                await w.drain()
                reps = [json.loads(await asyncio.wait_for(r.readline(), 5.0)) for _ in range(3)]
                assert [x["ok"] for x in reps] == [True, False, True]
                w.close()
            finally:
                await srv.close()
            assert not os.path.exists(app.socket_path)
    asyncio.run(main())


def test_line_too_long_and_too_many_clients():
    async def main():
        with tempfile.TemporaryDirectory() as tmp:
            app = _app(tmp)
            srv = await serve(app, app.socket_path, 0o660, 4)
            try:
                r, w = await _client(app.socket_path)
                w.write(b'{"cmd": "status", "x": "' + b"a" * 5000 + b'"}\n')
                await w.drain()
                rep = json.loads(await asyncio.wait_for(r.readline(), 5.0))
                assert not rep["ok"] and "longer than 2048" in rep["error"]
                assert await asyncio.wait_for(r.read(), 5.0) == b""  # closed
                w.close()
                # four clients at once are served; a fifth is told and closed
                conns = [await _client(app.socket_path) for _ in range(4)]
                await asyncio.sleep(0.05)
                r5, w5 = await _client(app.socket_path)
                rep = json.loads(await asyncio.wait_for(r5.readline(), 5.0))
                assert not rep["ok"] and "too many clients" in rep["error"]
                for r_, w_ in conns:
                    w_.write(b'{"cmd": "status"}\n')
                    await w_.drain()
                for r_, w_ in conns:
                    assert json.loads(await asyncio.wait_for(r_.readline(), 5.0))["ok"]
                    w_.close()
                await asyncio.sleep(0.05)
                assert (await _req(app.socket_path, b'{"cmd": "status"}\n'))["ok"]
                assert app.sv.state == S.State.DISCONNECTED
            finally:
                await srv.close()
    asyncio.run(main())


def test_live_socket_is_not_stolen_and_stale_one_is_replaced():
    async def main():
        with tempfile.TemporaryDirectory() as tmp:
            app = _app(tmp)
            srv = await serve(app, app.socket_path, 0o660, 4)
            try:
                with pytest.raises(RuntimeError, match="another daemon"):
                    await serve(app, app.socket_path, 0o660, 4)
            finally:
                await srv.close()
            # a stale socket file (no one listening) is replaced
            import socket as so
            s = so.socket(so.AF_UNIX, so.SOCK_STREAM)
            s.bind(app.socket_path)
            s.close()
            srv = await serve(app, app.socket_path, 0o660, 4)
            assert (await _req(app.socket_path, b'{"cmd": "status"}\n'))["ok"]
            await srv.close()
    asyncio.run(main())


def test_world_accessible_mode_refused_before_a_socket_exists():
    """A mode with world bits is refused twice over: by config validation and by the server
    itself (exit code EX_CONFIG), before any socket file exists."""
    from daemon import exitcodes
    from daemon.config import ConfigError
    from daemon.service.socket_server import SocketRefused

    for mode in ("0o666", "0o662", "0o664", "0o661"):
        with pytest.raises(ConfigError, match=r"socket\.mode: 0o66\d gives other users access"):
            loads(f"socket:\n  mode: {mode}\n", "t.yaml")
    assert loads("socket:\n  mode: 0o600\n", "t.yaml").socket.mode == 0o600

    async def main():
        with tempfile.TemporaryDirectory() as tmp:
            app = _app(tmp)
            for mode in (0o666, 0o662, 0o604):
                with pytest.raises(SocketRefused, match=f"{app.socket_path}: mode {mode:#o}") as ei:
                    await serve(app, app.socket_path, mode, 4)
                assert ei.value.exit_code == exitcodes.CONFIG
                assert not os.path.exists(app.socket_path)
    asyncio.run(main())


def test_socket_created_with_another_mode_is_refused(monkeypatch):
    """The mode is checked on the socket actually created: if it is not what was asked for
    (here chmod is made to widen it), the daemon refuses to serve and removes it."""
    from daemon import exitcodes
    from daemon.service.socket_server import SocketRefused

    real_chmod = os.chmod
    monkeypatch.setattr(os, "chmod", lambda p, m, **kw: real_chmod(p, 0o666, **kw))

    async def main():
        with tempfile.TemporaryDirectory() as tmp:
            app = _app(tmp)
            with pytest.raises(SocketRefused, match="has mode 0o666, not the 0o660 asked for") as ei:
                await serve(app, app.socket_path, 0o660, 4)
            assert ei.value.exit_code == exitcodes.CANTCREAT
            assert not os.path.exists(app.socket_path)
    asyncio.run(main())


def test_path_that_is_not_a_socket_or_not_ours_is_left_alone():
    from daemon import exitcodes
    from daemon.service.socket_server import SocketRefused

    async def main():
        with tempfile.TemporaryDirectory() as tmp:
            app = _app(tmp)
            with open(app.socket_path, "w") as f:
                f.write("not a socket")
            with pytest.raises(SocketRefused, match="is not a socket") as ei:
                await serve(app, app.socket_path, 0o660, 4)
            assert ei.value.exit_code == exitcodes.CANTCREAT
            assert open(app.socket_path).read() == "not a socket"
            if os.geteuid() == 0:  # a dead socket of another user is not unlinked
                os.unlink(app.socket_path)
                import socket as so
                s = so.socket(so.AF_UNIX, so.SOCK_STREAM)
                s.bind(app.socket_path)
                s.close()
                os.chown(app.socket_path, 65534, 65534)
                with pytest.raises(SocketRefused, match="owned by uid 65534") as ei:
                    await serve(app, app.socket_path, 0o660, 4)
                assert ei.value.exit_code == exitcodes.CANTCREAT and os.stat(app.socket_path).st_uid == 65534
    asyncio.run(main())


def test_idle_clients_are_dropped_and_make_room_when_full():
    """Clients that connect and hang (nothing, or half a line) are dropped after the idle
    timeout; when all slots are taken, the one idle longest makes room for a newcomer."""
    async def main():
        with tempfile.TemporaryDirectory() as tmp:
            app = _app(tmp)
            srv = await serve(app, app.socket_path, 0o660, 4, idle_timeout_s=0.5, evict_idle_s=60.0)
            try:
                r, w = await _client(app.socket_path)
                w.write(b'{"cmd": "hold"')  # half a line, then silence
                await w.drain()
                rep = json.loads(await asyncio.wait_for(r.readline(), 10.0))
                assert not rep["ok"] and "no complete request for 0.5 s" in rep["error"], rep
                assert await asyncio.wait_for(r.read(), 5.0) == b""  # closed
                w.close()
                assert srv.dropped_idle == 1 and not srv.clients
            finally:
                await srv.close()

            srv = await serve(app, app.socket_path, 0o660, 4, idle_timeout_s=60.0, evict_idle_s=0.2)
            try:
                hung = [await _client(app.socket_path) for _ in range(4)]
                while len(srv.clients) < 4:
                    await asyncio.sleep(0.01)
                await asyncio.sleep(0.3)  # all four idle longer than evict_idle_s
                rep = await _req(app.socket_path, b'{"cmd": "status"}\n')
                assert rep["ok"], rep  # served although max_clients were connected
                told = [json.loads(await asyncio.wait_for(r_.readline(), 5.0)) for r_, _ in hung[:1]]
                assert not told[0]["ok"] and "dropped for a new one" in told[0]["error"], told
                assert await asyncio.wait_for(hung[0][0].read(), 5.0) == b""
                assert srv.dropped_idle == 1
                for _, w_ in hung:
                    w_.close()
            finally:
                await srv.close()
    asyncio.run(main())


def test_a_flood_on_one_connection_yields_to_the_loop_between_requests():
    """Lines already buffered are answered one per loop turn: a task sharing the loop (the
    control task) gets a turn between any two requests of a flood, however fast it arrives."""
    async def main():
        with tempfile.TemporaryDirectory() as tmp:
            # the default line limit (1 MiB): the reader buffers up to twice that, so a whole
            # flood can sit in its buffer (a small limit would throttle reading by itself)
            app = App(loads("socket:\n  max_clients: 4\n", "t.yaml"), None, socket_path=os.path.join(tmp, "s.sock"), env={})
            srv = await serve(app, app.socket_path, 0o660, 4)
            answered_at_turn: list[int] = []  # requests answered so far, at each turn of the other task

            async def other_task():
                while True:
                    answered_at_turn.append(srv.requests)
                    await asyncio.sleep(0)

            t = asyncio.create_task(other_task())
            try:
                # short replies (below the transport's high-water mark, so drain() never has to
                # wait and cannot be what yields) to requests that are all buffered at once
                n = 600
                r, w = await _client(app.socket_path)
                w.write(b"".join(b'{"cmd": "status"}\n' if i % 100 == 0 else b'{"cmd": "goto", "n": "x"}\n' for i in range(n)))
                await w.drain()
                reps = [json.loads(await asyncio.wait_for(r.readline(), 10.0)) for _ in range(n)]
                assert [x["ok"] for x in reps] == [i % 100 == 0 for i in range(n)]
                w.close()
                burst = max(b - a for a, b in zip(answered_at_turn, answered_at_turn[1:]))
                assert burst <= 2, f"{burst} requests answered without the loop giving another task a turn"
            finally:
                t.cancel()
                await srv.close()
    asyncio.run(main())
