"""Hostile input on the control socket of a daemon that is flying (OFFBOARD hold, engaged).

Property (hypothesis): every request line that the protocol rejects is answered with one
``ok: false`` line naming what is wrong (or the connection is dropped), and the daemon keeps
flying exactly what it flew: same state, same setpoint, ground truth within 0.3 m of where the
hover settled. Plus huge lines, partial lines, floods, many clients at once, clients that
connect and hang, memory bounded, and a world-accessible socket refused at start-up.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
import types

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from daemon import commands as C
from daemon.sim.testing import free_udp_port
from tests import protocol_spec as spec
from tests.reliability.flying import Flying, rss_kb, run_flying
from tests.service.harness import daemon_process

pytestmark = pytest.mark.timeout(240)

CMDS = ["status", "engage", "takeoff", "goto", "velocity", "hold", "land", "release", "profile", "sticks", "waypoints", "follow"]
FIELDS = ["cmd", "mode", "alt_m", "n", "e", "d", "yaw_rad", "yaw_deg", "vn", "ve", "vd", "yaw_rate_rad_s", "yaw_rate_deg_s", "ttl_s",
          "name", "roll", "pitch", "yaw", "throttle", "points", "cruise_speed_m_s", "acceptance_radius_m", "offset"]

scalars = (st.none() | st.booleans() | st.integers(min_value=-(10 ** 400), max_value=10 ** 400)
           | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=12)
           | st.sampled_from(["OFFBOARD", "MANUAL", "sim", "../../etc/passwd", "\x00", "NaN", "1e999"]))
values = st.recursive(scalars, lambda c: st.lists(c, max_size=5) | st.dictionaries(st.text(max_size=6), c, max_size=4), max_leaves=12)
objects = st.builds(lambda cmd, args: {"cmd": cmd, **args},
                    st.sampled_from(CMDS) | st.text(max_size=10) | values,
                    st.dictionaries(st.sampled_from(FIELDS) | st.text(max_size=8), values, max_size=6))


def _dump(obj: object) -> bytes:
    try:
        return json.dumps(obj).encode()  # NaN/Infinity literals and 400-digit ints on purpose
    except (ValueError, TypeError):
        return b"{}"


lines = st.one_of(
    objects.map(_dump),
    objects.map(_dump).flatmap(lambda b: st.integers(0, max(0, len(b) - 1)).map(lambda i: b[:i])),  # cut short
    st.binary(max_size=300),
    st.text(max_size=200).map(lambda s: s.encode("utf-8", "surrogatepass") if s else b""),
    values.map(_dump),  # JSON that is not an object
).map(lambda b: b.replace(b"\n", b" ") + b"\n")


def _verdict(f: Flying, line: bytes) -> spec.Valid | spec.Invalid:
    """What the protocol says about the line: the oracle is tests/protocol_spec.py (written
    from the protocol's documentation and the daemon's configured limits), never the parser
    under test, so a parser that wrongly accepts a line is caught here, not filtered out."""
    cfg = f.app.cfg
    return spec.judge(line.rstrip(b"\n"), cfg.limits, profiles=tuple(cfg.profiles), geofence=cfg.failsafe.geofence)


def test_hostile_requests_while_flying():
    """One flight: fuzzed requests, then huge and partial lines and many clients at once."""

    def attack(f: Flying) -> None:
        fuzzed_requests_answered_and_change_nothing(f)
        with f.requests_watched() as served:
            huge_partial_and_many_clients(f)
        _flew_on_or_failed_safe_by_itself(f, served, "huge, partial lines and many clients")

    run_flying(attack)


def test_floods_and_hung_clients_while_flying():
    """One flight, two attacks, both judged (all problems reported together):
    - a flood of 3000 requests on one connection: every line answered in order, and the
      control loop never held up by it (judged by the loop thread's CPU time between ticks);
    - max_clients clients that connect and hang must not lock the operator out: they are
      dropped (issue 8: every client answered or dropped), waited for up to 30 s wall."""
    problems: list[str] = []

    def attack(f: Flying) -> None:
        for check in (hung_clients_do_not_lock_out_the_operator, flood_answered_in_order_without_disturbing):
            try:
                check(f)
            except AssertionError as e:
                problems.append(f"{check.__name__}: {e}")
            if f.app.sv.state.value != "engaged":
                break  # failed safe (judged by the check): the next attack needs a flight to disturb

    run_flying(attack)
    assert not problems, "\n".join(problems)


def fuzzed_requests_answered_and_change_nothing(flying: Flying) -> None:
    """Fuzzed lines (garbage, cut-short, non-objects) and requests valid except for exactly one
    fault, for every command with arguments: each one the protocol rejects must be answered
    ``ok: false`` (naming the faulty field where there is one) and change nothing. A line the
    protocol accepts as a command other than status would rightly change the flight: such
    lines (rare: the generators aim at faults) are not sent, and counted."""
    seen = {"rejected": 0, "status": 0, "dropped": 0, "valid_not_sent": 0}
    lim = flying.app.cfg.limits
    one_fault = spec.one_fault_requests(lim).map(lambda f: f.line.encode() + b"\n")

    @settings(max_examples=250, deadline=None, database=None, suppress_health_check=list(HealthCheck))
    @given(line=st.one_of(lines, one_fault, one_fault))
    def prop(line: bytes) -> None:
        verdict = _verdict(flying, line)
        if isinstance(verdict, spec.Valid) and not isinstance(verdict.cmd, C.Status):
            seen["valid_not_sent"] += 1
            return
        rep = flying.request(line)
        if not rep:
            assert not line.strip(), f"dropped without a reply: {line[:80]!r}"
            seen["dropped"] += 1
            return
        assert rep.endswith(b"\n") and rep.count(b"\n") == 1, rep[:200]
        r = json.loads(rep)
        if isinstance(verdict, spec.Valid):  # a status request
            assert r["ok"] and "state" in r, r  # (engaged or not: judged at the end, with the cause)
            seen["status"] += 1
        else:
            assert not r["ok"], f"the protocol rejects this line, the daemon accepted it: {line[:200]!r} -> {r}"
            assert isinstance(r["error"], str) and r["error"], r
            if verdict.field is not None:  # named (as given, or quoted as the error quotes it)
                tok = verdict.field.split("/")[0][:64]
                assert tok in r["error"] or repr(tok) in r["error"], (line[:200], verdict.field, r["error"])
            seen["rejected"] += 1
        assert not served.accepted, f"a command was accepted: {served.accepted} (line {line[:200]!r})"

    with flying.requests_watched() as served:
        prop()
    print(f"hostile fuzz: {seen}; worst loop CPU between ticks {served.worst_cpu_between_ticks_s() * 1e3:.1f} ms")
    assert seen["rejected"] > 150 and seen["valid_not_sent"] < 50, seen
    _flew_on_or_failed_safe_by_itself(flying, served, "fuzzed requests")


def _flew_on_or_failed_safe_by_itself(flying: Flying, served, what: str) -> None:
    """Still flying what it flew; or, if the daemon failed safe meanwhile, shown not to be the
    requests' doing (see Flying.failsafe_not_caused_by_requests) and the vehicle in Hold."""
    served.assert_loop_never_held()
    why = flying.failsafe_not_caused_by_requests(served)
    if why is None:
        flying.assert_still_flying_what_it_flew()
    else:
        print(f"{what}: the daemon failed safe meanwhile, not because of the requests: {why}")


def _raw(path: str) -> socket.socket:
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(15.0)
    s.connect(path)
    return s


def _read_lines(s: socket.socket, n: int) -> list[bytes]:
    buf = b""
    while buf.count(b"\n") < n:
        chunk = s.recv(1 << 16)
        if not chunk:
            break
        buf += chunk
    return buf.splitlines()


def huge_partial_and_many_clients(flying: Flying) -> None:
    limit = flying.app.cfg.limits.max_request_bytes
    # a line longer than the limit: an error naming the limit, then the connection is closed
    s = _raw(flying.sock)
    try:
        try:
            s.sendall(b'{"cmd": "status", "x": "' + b"a" * (limit + 100))
        except (BrokenPipeError, ConnectionResetError):
            pass
        got = _read_lines(s, 1)
        assert got and not json.loads(got[0])["ok"] and str(limit) in json.loads(got[0])["error"], got[:1]
        assert s.recv(1) == b""  # closed
    finally:
        s.close()

    # a partial line, then the client closes its side: answered (as a malformed request)
    rep = flying.request(b'{"cmd": "goto", "n": 1')
    assert rep and not json.loads(rep)["ok"], rep

    # many clients at once: each is served or told there are too many, none is left unanswered
    maxc = flying.app.cfg.socket.max_clients
    socks = [_raw(flying.sock) for _ in range(3 * maxc)]
    try:
        for x in socks:
            try:
                x.sendall(b'{"cmd": "status"}\n')
            except (BrokenPipeError, ConnectionResetError):
                pass  # a client over the limit may be told so and closed before it writes
        replies = [json.loads(_read_lines(x, 1)[0]) for x in socks]
    finally:
        for x in socks:
            x.close()
    served = sum(r["ok"] for r in replies)
    assert served >= maxc, served
    assert all(r["ok"] or "too many clients" in r["error"] for r in replies), replies


def flood_answered_in_order_without_disturbing(flying: Flying) -> None:
    """A flood on one connection: every line answered, in order, and the control loop never held
    up by it: between any two control ticks, answering took less than half of loop_stall_s of
    the loop thread's CPU time (CPU, not wall time: a busy host does not count against it). A
    failsafe meanwhile is then the host's doing, not the flood's; it must have left the vehicle
    in Hold."""
    s = _raw(flying.sock)
    watch = flying.requests_watched()
    served = watch.__enter__()
    try:
        n = 3000
        body = b"".join((b'{"cmd": "status"}\n' if i % 3 == 0 else b'{"cmd": "goto", "n": "x"}\n') for i in range(n))
        sender = threading.Thread(target=s.sendall, args=(body,))
        sender.start()
        got = _read_lines(s, n)
        sender.join(30.0)
        assert len(got) == n, len(got)
        oks = [json.loads(x)["ok"] for x in got]
        assert oks == [i % 3 == 0 for i in range(n)]
    finally:
        s.close()
        watch.__exit__(None, None, None)
    assert sum(len(v) for v in served.cpu_by_tick.values()) == n
    assert len(served.cpu_by_tick) > 1, "the whole flood was answered within one control tick"
    print(f"flood: {n} requests over {len(served.cpu_by_tick)} control ticks; worst loop CPU between ticks "
          f"{served.worst_cpu_between_ticks_s() * 1e3:.1f} ms")
    _flew_on_or_failed_safe_by_itself(flying, served, "flood")


def hung_clients_do_not_lock_out_the_operator(flying: Flying) -> None:
    """Clients that connect and never send (or send half a line and hang) must not keep a
    ``hold``/``land`` from the operator out forever: they are dropped (issue 8: every client
    answered or dropped). The daemon's own idle timeout is what they get: the operator is
    answered within 3x that (a liveness bound, from the daemon's setting, not a latency one)."""
    maxc = flying.app.cfg.socket.max_clients
    bound_s = 3 * flying.app._server.idle_timeout_s
    watch = flying.requests_watched()
    served = watch.__enter__()
    hung = [_raw(flying.sock) for _ in range(maxc)]
    hung[0].sendall(b'{"cmd": "hold"')  # half a line, then silence
    try:
        time.sleep(0.5)
        answered = None
        end = time.monotonic() + bound_s
        while time.monotonic() < end:
            rep = json.loads(flying.request(b'{"cmd": "status"}\n') or b'{"ok": false, "error": "dropped"}')
            if rep["ok"]:
                answered = rep
                break
            time.sleep(1.0)
        dropped = 0
        for x in hung:
            x.settimeout(0.2)
            try:
                dropped += x.recv(1 << 16) == b""
            except (socket.timeout, ConnectionResetError):
                pass
        assert answered is not None, (f"{maxc} idle clients (max_clients) locked every other client out for {bound_s:g} s; "
                                      f"{dropped} of them dropped: no idle timeout on the control socket")
    finally:
        for x in hung:
            x.close()
        watch.__exit__(None, None, None)
    _flew_on_or_failed_safe_by_itself(flying, served, "hung clients")


def _fake_vehicle() -> types.SimpleNamespace:
    return types.SimpleNamespace(mavlink_url=f"udpin://127.0.0.1:{free_udp_port()}")  # nobody there


def _served(d) -> bool:
    try:
        return bool(d.ctl("status").get("ok"))
    except (OSError, ValueError):
        return False


def test_memory_bounded_under_hostile_clients(tmp_path):
    with daemon_process(_fake_vehicle(), tmp=str(tmp_path)) as d:
        d.wait_ready(lambda s: s["state"] == "disconnected")
        limit = 1 << 20
        rss0 = rss_kb(d.proc.pid)
        for round_ in range(3):
            socks = []
            for _ in range(8):  # max_clients, each holding a line of almost the limit
                s = _raw(d.sock)
                s.sendall(b'{"cmd": "status", "pad": "' + b"x" * (limit - 100))
                socks.append(s)
            flood = _raw(d.sock)
            for s in socks:
                s.close()
            flood.close()
            # the daemon reaps the closed clients on its next loop turns; until then a new client
            # may be told "too many clients" (that is the limit working, not this test's subject)
            end = time.monotonic() + 10.0
            while not _served(d) and time.monotonic() < end:
                time.sleep(0.05)
            s = _raw(d.sock)
            s.sendall(b'{"cmd": "nope"}\n' * 5000)
            assert len(_read_lines(s, 5000)) == 5000
            s.close()
        time.sleep(0.5)
        rss1 = rss_kb(d.proc.pid)
        print(f"hostile_memory rss_start_kb={rss0} rss_end_kb={rss1}")
        assert d.proc.poll() is None, d.tail()
        assert d.ctl("status")["ok"]
        # 8 clients x 1 MiB buffered at most at any time; allow interpreter slack
        assert rss1 - rss0 < 48 * 1024, (rss0, rss1)


@pytest.mark.parametrize("mode", ["0o666", "0o662"])
def test_world_accessible_socket_refused_at_startup(tmp_path, mode):
    """The control socket flies the vehicle: a mode that lets other users in must be refused
    (config error or start-up refusal), never served."""
    with daemon_process(_fake_vehicle(), config=f"socket:\n  mode: {mode}\n", tmp=str(tmp_path)) as d:
        rc, answered = None, False
        end = time.monotonic() + 30.0
        while time.monotonic() < end and rc is None and not answered:
            try:
                rc = d.proc.wait(timeout=0.2)
            except subprocess.TimeoutExpired:
                try:
                    answered = bool(d.ctl("status").get("ok"))  # it serves: no need to wait longer
                except (OSError, ValueError):
                    pass
        mode_now = oct(os.stat(d.sock).st_mode & 0o777) if os.path.exists(d.sock) else None
        assert not answered and rc not in (None, 0), f"daemon started and serves a socket with mode {mode_now} (configured {mode}); rc={rc}"
        assert "socket" in d.tail(), d.tail()


def test_socket_path_taken_by_someone_else_is_refused_at_startup(tmp_path):
    """A live socket of another user at the path (someone squatting it), or a file that is not a
    socket: the daemon refuses to start (naming the path) and leaves it alone."""
    sock_path = tmp_path / "d.sock"
    squatter = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    squatter.bind(str(sock_path))
    squatter.listen(1)
    if os.geteuid() == 0:
        os.chown(sock_path, 65534, 65534)
    try:
        with daemon_process(_fake_vehicle(), tmp=str(tmp_path)) as d:
            rc = d.proc.wait(timeout=60.0)
            assert rc != 0 and str(sock_path) in d.tail(), (rc, d.tail())
        assert sock_path.exists() and os.stat(sock_path).st_uid == (65534 if os.geteuid() == 0 else os.geteuid())
    finally:
        squatter.close()
    sock_path.unlink()
    sock_path.write_text("not a socket")
    with daemon_process(_fake_vehicle(), tmp=str(tmp_path)) as d:
        rc = d.proc.wait(timeout=60.0)
        assert rc != 0 and "not a socket" in d.tail(), (rc, d.tail())
    assert sock_path.read_text() == "not a socket"
