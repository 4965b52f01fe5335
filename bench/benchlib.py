"""Shared helpers for bench/runtime.py and bench/flight_quality.py.

Machine description, /proc figures of a process, percentiles, a daemon started as its own
process (reusing tests/service/harness.DaemonProc for its socket client and cleanup), and the
``--write-docs`` support: each script owns one marked section of docs/BENCHMARKS.md and
replaces only that section.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import math
import os
import platform
import re
import subprocess
import sys
import tempfile
from typing import Any, Iterator, Sequence

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DOCS = os.path.join(REPO, "docs", "BENCHMARKS.md")
FIG_DIR = os.path.join(REPO, "docs", "bench")
CLK_TCK = os.sysconf("SC_CLK_TCK")

if REPO not in sys.path:
    sys.path.insert(0, REPO)


# ---------------------------------------------------------------- machine
def machine() -> dict[str, str]:
    cpu = "?"
    with contextlib.suppress(OSError):
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    vers = {}
    for mod in ("numpy", "mavsdk", "pymavlink"):
        try:
            from importlib.metadata import version

            vers[mod] = version(mod)
        except Exception:
            vers[mod] = "?"
    return {"nproc": str(os.cpu_count()), "cpu": cpu, "python": platform.python_version(),
            "numpy": vers["numpy"], "mavsdk": vers["mavsdk"], "pymavlink": vers["pymavlink"],
            "kernel": platform.release()}


def loadavg() -> str:
    with contextlib.suppress(OSError):
        return " ".join(open("/proc/loadavg").read().split()[:3])
    return "?"


def now_utc() -> str:
    return _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")


# ---------------------------------------------------------------- /proc
def cpu_seconds(pid: int) -> float:
    """utime + stime of the whole process (all threads), s."""
    with open(f"/proc/{pid}/stat") as f:
        rest = f.read().rsplit(")", 1)[1].split()
    return (int(rest[11]) + int(rest[12])) / CLK_TCK


def mem_kb(pid: int) -> dict[str, int]:
    out = {}
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith(("VmRSS:", "VmHWM:")):
                k, v = line.split(":")
                out[k] = int(v.split()[0])
    return out


# ---------------------------------------------------------------- statistics
def pct(values: Sequence[float], q: float) -> float:
    v = sorted(x for x in values if x is not None and math.isfinite(x))
    if not v:
        return math.nan
    k = (len(v) - 1) * q / 100.0
    lo = int(math.floor(k))
    hi = min(len(v) - 1, lo + 1)
    return v[lo] + (v[hi] - v[lo]) * (k - lo)


def fmt(x: Any, nd: int = 3) -> str:
    if isinstance(x, bool) or x is None:
        return str(x)
    if isinstance(x, int):
        return str(x)
    if isinstance(x, float):
        if not math.isfinite(x):
            return "nan"
        return f"{x:.{nd}f}"
    return str(x)


def kv_line(name: str, figures: dict[str, Any]) -> str:
    return name + " " + " ".join(f"{k}={fmt(v)}" for k, v in figures.items())


# ---------------------------------------------------------------- daemon process
def daemon_config(rate_hz: float, profile: str = "sim", extra: str = "") -> str:
    return (f"control:\n  rate_hz: {rate_hz}\n  profile: {profile}\n"
            "log:\n  level: info\n  format: json\n" + extra)


@contextlib.contextmanager
def daemon_proc(sim: Any, config: str, record: str | None = None, repo: str | None = None) -> Iterator[Any]:
    """The daemon as its own process against ``sim``: ``python -m daemon run``, or with
    ``record`` the same daemon with a per-tick record (bench/daemonprobe.py). ``repo``: the
    daemon (and probe) of another checkout, e.g. main, for a before/after in one run. Killed on exit."""
    sys.path.insert(0, os.path.join(REPO, "tests", "service"))
    from harness import DaemonProc  # tests/service/harness.py: socket client, wait, kill

    tmp = tempfile.mkdtemp(prefix="offboardd-bench-")
    cfg_path = os.path.join(tmp, "offboardd.yaml")
    with open(cfg_path, "w") as f:
        f.write(config)
    sock = os.path.join(tmp, "d.sock")
    log_path = os.path.join(tmp, "daemon.log")
    code = repo or REPO
    env = dict(os.environ, PYTHONUNBUFFERED="1", PYTHONPATH=code)
    env.pop("NOTIFY_SOCKET", None)
    if record:
        cmd = [sys.executable, "-m", "bench.daemonprobe", "--record", record]
    else:
        cmd = [sys.executable, "-m", "daemon", "run"]
    cmd += ["--config", cfg_path, "--connect", sim.mavlink_url, "--socket", sock]
    with open(log_path, "wb") as err:
        proc = subprocess.Popen(cmd, stdout=err, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                start_new_session=True, env=env, cwd=code)
    d = DaemonProc(proc, sock, cfg_path, log_path)
    d.tmp = tmp  # type: ignore[attr-defined]
    try:
        yield d
    finally:
        d.kill()
        import shutil

        shutil.rmtree(tmp, ignore_errors=True)


def stop_daemon(d: Any, timeout_s: float = 15.0) -> int | None:
    """SIGTERM (the daemon hands the vehicle to Hold and exits); SIGKILL if it does not."""
    import signal

    if d.proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.kill(d.proc.pid, signal.SIGTERM)
        try:
            d.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            d.kill()
    return d.proc.returncode


# ---------------------------------------------------------------- docs
def write_section(name: str, body: str) -> None:
    """Replace (or append) the section between ``<!-- bench:NAME -->`` markers."""
    os.makedirs(os.path.dirname(DOCS), exist_ok=True)
    text = open(DOCS).read() if os.path.exists(DOCS) else ""
    begin, end = f"<!-- bench:{name} begin -->", f"<!-- bench:{name} end -->"
    block = f"{begin}\n{body.rstrip()}\n{end}"
    pat = re.compile(re.escape(begin) + r".*?" + re.escape(end), re.S)
    if pat.search(text):
        text = pat.sub(lambda _m: block, text)
    elif name == "header":  # the header goes first
        rest = text.lstrip()
        if rest.startswith("# Benchmarks\n"):
            rest = rest[len("# Benchmarks\n"):].lstrip()
        text = block + "\n\n" + rest
    else:
        text = text.rstrip() + "\n\n" + block + "\n"
    with open(DOCS, "w") as f:
        f.write(text)


def machine_md(extra: dict[str, str] | None = None) -> str:
    m = machine()
    lines = [f"- date: {now_utc()}",
             f"- machine: nproc {m['nproc']}, {m['cpu']}, kernel {m['kernel']}",
             f"- Python {m['python']}, numpy {m['numpy']}, mavsdk {m['mavsdk']}, pymavlink {m['pymavlink']}"]
    for k, v in (extra or {}).items():
        lines.append(f"- {k}: {v}")
    return "\n".join(lines)
