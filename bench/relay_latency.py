"""What the fault-injecting relay (daemon/px4sitl/relay.py) adds to a datagram when idle.

Two loopback UDP peers exchange MAVLink-sized datagrams (a packed PX4 datagram is a few hundred
bytes) at a steady rate, interleaved in one run: direct A -> B, and A -> relay -> B. Latency is
one-way on the host's monotonic clock (sender and receivers are threads of this process; the
relay runs in a process of its own, so the peers' threads do not hold its GIL: in the tests it
shares the test process with the ground-truth reader, see docs/BENCHMARKS.md).

    .venv/bin/python bench/relay_latency.py                 # 4000 datagrams each way, 500 Hz
    .venv/bin/python bench/relay_latency.py --n 1000

Last line: ``relay_latency direct_p50_us=... relay_p50_us=... added_p99_us=...``.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import socket
import statistics
import struct
import sys
import threading
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from daemon.px4sitl.relay import Relay  # noqa: E402


def _port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    p = s.getsockname()[1]
    s.close()
    return p


def _relay_proc(relay_port: int, px4_port: int, daemon_port: int, stop: "mp.synchronize.Event", q: "mp.Queue[list[float]]") -> None:
    # the relay's own work per datagram (receive returned -> sent), apart from waking up
    work_us: list[float] = []
    inner = Relay._on_datagram

    def timed(self: Relay, direction: str, data: bytes) -> None:
        t = time.perf_counter_ns()
        inner(self, direction, data)
        work_us.append((time.perf_counter_ns() - t) / 1000.0)

    Relay._on_datagram = timed  # type: ignore[method-assign]
    with Relay(relay_port, px4_port, daemon_port=daemon_port):
        stop.wait()
    q.put(work_us)


def pct(xs: list[float], p: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(p / 100.0 * len(xs)))]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=4000, help="datagrams per path")
    ap.add_argument("--rate", type=float, default=500.0, help="datagrams per second (both paths together)")
    ap.add_argument("--size", type=int, default=280, help="datagram bytes")
    ap.add_argument("--write-docs", action="store_true", help="write the relay_latency section of docs/BENCHMARKS.md")
    args = ap.parse_args()

    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)   # stands for PX4 (its 14580+N)
    sender.bind(("127.0.0.1", 0))
    relay_port = _port()                                        # stands for 14540+N
    via_relay = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # the daemon behind the relay
    via_relay.bind(("127.0.0.1", 0))
    stop = mp.Event()
    q: mp.Queue[list[float]] = mp.Queue()
    relay = mp.Process(target=_relay_proc, args=(relay_port, sender.getsockname()[1], via_relay.getsockname()[1], stop, q), daemon=True)
    relay.start()
    time.sleep(1.0)  # the relay is up
    direct = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)     # the daemon without it
    direct.bind(("127.0.0.1", 0))

    lat: dict[str, list[float]] = {"direct": [], "relay": []}
    done = threading.Event()

    def receiver(sock: socket.socket, key: str) -> None:
        sock.settimeout(0.5)
        while not done.is_set():
            try:
                data = sock.recv(65536)
            except socket.timeout:
                continue
            t = time.perf_counter_ns()
            lat[key].append((t - struct.unpack_from("<q", data, 10)[0]) / 1000.0)

    threads = [threading.Thread(target=receiver, args=(direct, "direct"), daemon=True),
               threading.Thread(target=receiver, args=(via_relay, "relay"), daemon=True)]
    for th in threads:
        th.start()
    pad = b"\xfd" + bytes([min(255, args.size - 12)]) + b"\x00" * 8  # a MAVLink v2-looking header
    period = 1.0 / args.rate
    nxt = time.perf_counter()
    for k in range(2 * args.n):
        nxt += period
        while time.perf_counter() < nxt:
            time.sleep(max(0.0, nxt - time.perf_counter() - 0.0005))
        payload = pad + struct.pack("<q", time.perf_counter_ns())
        payload += b"\x00" * (args.size - len(payload))
        if k % 2:
            sender.sendto(payload, direct.getsockname())
        else:
            sender.sendto(payload, ("127.0.0.1", relay_port))
    time.sleep(0.5)
    done.set()
    for th in threads:
        th.join(2.0)
    stop.set()
    work = q.get(timeout=10.0)
    relay.join(5.0)
    for s in (sender, via_relay, direct):
        s.close()

    load = os.getloadavg()
    lines: list[str] = []
    lines.append(f"# {args.n} datagrams per path of {args.size} B at {args.rate:g}/s interleaved; load {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    lines.append(f"{'path':8} {'n':>6} {'p50 us':>8} {'p90 us':>8} {'p99 us':>8} {'max us':>8}")
    for key in ("direct", "relay"):
        xs = lat[key]
        lines.append(f"{key:8} {len(xs):6d} {statistics.median(xs):8.1f} {pct(xs, 90):8.1f} {pct(xs, 99):8.1f} {max(xs):8.1f}")
    lines.append(f"{'relay work':10} {len(work):4d} {statistics.median(work):8.1f} {pct(work, 90):8.1f} {pct(work, 99):8.1f} {max(work):8.1f}"
                 "   (inside the relay: datagram in hand -> sent)")
    d50, r50 = statistics.median(lat["direct"]), statistics.median(lat["relay"])
    d99, r99 = pct(lat["direct"], 99), pct(lat["relay"], 99)
    lines.append(f"relay_latency direct_p50_us={d50:.1f} relay_p50_us={r50:.1f} added_p50_us={r50 - d50:.1f} "
          f"direct_p99_us={d99:.1f} relay_p99_us={r99:.1f} added_p99_us={r99 - d99:.1f} "
          f"work_p50_us={statistics.median(work):.1f} work_p99_us={pct(work, 99):.1f} "
          f"lost_direct={args.n - len(lat['direct'])} lost_relay={args.n - len(lat['relay'])}")
    for text in lines:
        print(text)
    if args.write_docs:
        from bench.benchlib import write_section

        when = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
        body = "\n".join([
            "## relay_latency (what daemon/px4sitl/relay.py adds to a datagram, idle)",
            "",
            f"`.venv/bin/python bench/relay_latency.py --n {args.n} --write-docs`, {when}, nproc {os.cpu_count()}, "
            f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} (the host shared with other engineers' PX4 runs).",
            "One-way loopback latency of the same datagrams, interleaved in one run, direct and through the relay",
            "(relay in its own process), and the relay's own work per datagram (in hand -> sent). The added",
            "latency is that work plus one more process wake-up; at a high load average the wake-ups dominate",
            "the p99 of both paths (the direct path's p99 shows it).",
            "",
            "```", *lines, "```",
            "",
            (f"Target (< 1 ms added at p99 when idle): met, {r99 - d99:.0f} us." if r99 - d99 < 1000.0 else
             f"Target (< 1 ms added at p99 when idle): NOT demonstrated on this host: {(r99 - d99) / 1000:.1f} ms added "
             f"at p99 with the load average at {load[0]:.1f} on 2 cores, where the direct path's own p99 is "
             f"{d99 / 1000:.1f} ms; the relay's median work is {statistics.median(work):.0f} us and its median added "
             f"latency {r50 - d50:.0f} us. Rerun on a quiet host."),
        ])
        write_section("relay_latency", body)
    return 0


if __name__ == "__main__":
    sys.exit(main())
