"""Start and stop a real PX4 SITL instance (``run.sh`` of a PX4 SIH build) for tests and benches.

    with start_px4(params={"COM_OBL_RC_ACT": 5}) as px4:
        url = px4.mavsdk_url              # udpin://127.0.0.1:14540+N, the onboard link
        t = px4.truth.wait_for(lambda t: t.mode == "AUTO_LOITER", sim_timeout_s=10)
        px4.shell("param", "set", "COM_OF_LOSS_T", "1.5")

Instance numbers 0..9 are PX4's multi-vehicle convention (ports 14540+N, 19410+N, ...). One is
taken only while we hold its lock file (``fcntl.flock``) AND PX4's ports for it are free, so test
processes, benches and a developer's hand-started PX4 never share an instance. Every wait is
bounded; ``close()`` stops PX4's whole process group, reaps it, releases the instance and removes
the working dir unless asked to keep it (a failed test keeps its log). A kept working dir is moved
to ``keep_in`` when one is given (the test tier: pytest's tmp_path, which outlives the run's temp
dir), so the person after a failed run finds it where the failure report says.
"""

from __future__ import annotations

import fcntl
import os
import re
import shutil
import socket
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

from daemon.procgroup import stop_group

from .ground_truth import GroundTruth

ENV_VAR = "OFFBOARDD_PX4_SITL"
HOW_TO_GET = (f"real PX4 SITL not found: build PX4-Autopilot (`make px4_sitl sihsim_quadx`, or use a "
              f"prebuilt SIH bundle with run.sh) and set {ENV_VAR}=/path/to/run.sh, or place it at "
              f"../shared/px4-sitl/run.sh beside this checkout")
READY_LINE = "Startup script returned successfully"
ARMABLE_LINE = "Ready for takeoff!"
START_TIMEOUT_S = 60.0     # wall: boot is 1-5 s; generous for a loaded 2-core host
INSTANCES = range(10)


class Px4Error(RuntimeError):
    pass


def find_run_sh() -> Path | None:
    """``$OFFBOARDD_PX4_SITL`` (run.sh, or the folder holding it), else ``../shared/px4-sitl/run.sh``
    beside the checkout this package was imported from. None when neither exists."""
    env = os.environ.get(ENV_VAR, "").strip()
    if env:
        p = Path(env)
        if p.is_dir():
            p = p / "run.sh"
        return p if p.is_file() else None
    checkout = Path(__file__).resolve().parents[2]
    p = checkout.parent / "shared" / "px4-sitl" / "run.sh"
    return p if p.is_file() else None


@dataclass(frozen=True)
class Ports:
    """PX4's loopback ports for instance N (px4-rc.mavlink and our run.sh)."""

    instance: int

    @property
    def onboard(self) -> int:        # PX4 sends the onboard/API link here; MAVSDK binds it
        return 14540 + self.instance

    @property
    def onboard_px4(self) -> int:    # PX4's own end of the onboard link
        return 14580 + self.instance

    @property
    def gcs_px4(self) -> int:        # PX4's end of the GCS link (it sends to 14550, shared)
        return 18570 + self.instance

    @property
    def truth(self) -> int:          # SIH ground truth arrives here
        return 19410 + self.instance

    @property
    def truth_px4(self) -> int:
        return 19450 + self.instance

    @property
    def sysid(self) -> int:
        return self.instance + 1


def _lock_dir() -> Path:
    # Not the temp dir: the locks must be shared by every process on the machine whatever TMPDIR
    # each test run uses, and they are not leftovers of a run.
    for d in ("/run/lock", "/var/lock"):
        if os.access(d, os.W_OK):
            return Path(d)
    return Path("/tmp")


def _udp_free(port: int) -> bool:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind(("127.0.0.1", port))
        return True
    except OSError:
        return False
    finally:
        s.close()


def allocate_instance(preferred: int | None = None) -> tuple[int, int]:
    """(instance, lock fd): the first instance whose lock we get and whose ports are free."""
    order = list(INSTANCES)
    if preferred is not None and preferred in order:
        order.remove(preferred)
        order.insert(0, preferred)
    for n in order:
        path = _lock_dir() / f"offboardd-px4-instance-{n}.lock"
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            continue
        p = Ports(n)
        # p.onboard too: a daemon or relay of an earlier run still bound there would hear this PX4
        if all(_udp_free(port) for port in (p.onboard, p.onboard_px4, p.gcs_px4, p.truth, p.truth_px4)):
            os.ftruncate(fd, 0)
            os.write(fd, f"{os.getpid()}\n".encode())
            return n, fd
        os.close(fd)  # someone else's PX4 runs on it: leave it alone
    raise Px4Error("no free PX4 SITL instance (0..9): all locked or their ports in use")


class Px4Sitl:
    """A running PX4 SITL instance with its ground-truth reader."""

    def __init__(self, proc: subprocess.Popen[bytes], instance: int, lock_fd: int, workdir: Path,
                 owns_workdir: bool, keep_in: Path | None = None) -> None:
        self.proc = proc
        self.instance = instance
        self.ports = Ports(instance)
        self.workdir = workdir
        self.log_path = workdir / "px4.log"
        self._lock_fd: int | None = lock_fd
        self._owns_workdir = owns_workdir
        self.keep_workdir = False
        self.keep_in = keep_in  # where a kept working dir goes once PX4 is stopped (None: stays)
        self._closed = False
        self.boot_params: dict[str, float | int] = {}
        # Why this instance must not be reused (a test changed it beyond what a landing undoes:
        # a parameter, a drained battery, a failure); None while it is clean.
        self.dirty: str | None = None
        self.params_changed: dict[str, str] = {}
        self.mavsdk_url = f"udpin://127.0.0.1:{self.ports.onboard}"
        self.truth = GroundTruth(self.ports.truth, on_error=self._tail_note)

    # -- diagnostics -------------------------------------------------------------------------
    def hold_lock(self) -> tuple[int, int]:
        """(instance, a duplicate of its lock fd): the flock stays held after close(), for a restart
        on the same instance (pass it to start_px4(held_lock=...))."""
        assert self._lock_fd is not None
        return self.instance, os.dup(self._lock_fd)

    def log_text(self) -> str:
        try:
            return self.log_path.read_bytes().decode(errors="replace")
        except OSError:
            return ""

    def log_tail(self, lines: int = 40) -> str:
        return "\n".join(self.log_text().splitlines()[-lines:])

    def _tail_note(self) -> str:
        rc = self.proc.poll()
        state = "running" if rc is None else f"exited with {rc}"
        return f"\n--- PX4 instance {self.instance} ({state}) log tail ---\n{self.log_tail()}"

    def alive(self) -> bool:
        return self.proc.poll() is None

    # -- waiting -----------------------------------------------------------------------------
    def wait_log(self, pattern: str, timeout_s: float = START_TIMEOUT_S, start: int = 0) -> re.Match[str]:
        """Wait (wall time, bounded) for a line matching ``pattern`` in PX4's console log."""
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout_s
        while True:
            m = rx.search(self.log_text(), start)
            if m:
                return m
            if not self.alive():
                raise Px4Error(f"PX4 exited before {pattern!r}{self._tail_note()}")
            if time.monotonic() > deadline:
                raise Px4Error(f"PX4 did not print {pattern!r} within {timeout_s} s{self._tail_note()}")
            time.sleep(0.05)

    # -- acting ------------------------------------------------------------------------------
    def shell(self, command: str, *args: str, timeout_s: float = 20.0) -> str:
        """Run one PX4 shell command in this instance (``px4-<command> --instance N args``)."""
        exe = self.workdir / "bin" / f"px4-{command}"
        r = subprocess.run([str(exe), "--instance", str(self.instance), *args], cwd=self.workdir,
                           capture_output=True, timeout=timeout_s, stdin=subprocess.DEVNULL)
        out = (r.stdout + r.stderr).decode(errors="replace")
        if r.returncode != 0:
            raise Px4Error(f"px4-{command} {' '.join(args)} failed ({r.returncode}): {out.strip()}")
        return out

    def param_set(self, name: str, value: float | int) -> None:
        """Set a parameter now; the instance then counts as changed (``dirty``) for reuse."""
        self.shell("param", "set", name, str(value))
        self.params_changed[name] = str(value)
        self.dirty = self.dirty or f"param {name} set to {value}"

    def mark_dirty(self, reason: str) -> None:
        """Do not hand this instance to another test (e.g. its battery was drained)."""
        self.dirty = self.dirty or reason

    def preflight_ok(self) -> tuple[bool, str]:
        """PX4's own pre-arm verdict now (``commander check``): (armable, what it said)."""
        try:
            out = self.shell("commander", "check")
        except (Px4Error, subprocess.TimeoutExpired) as exc:
            return False, str(exc)
        return "Preflight check: OK" in out, out.strip()

    def param_get(self, name: str) -> str:
        out = self.shell("param", "show", name)
        m = re.search(rf"{re.escape(name)} \[[^\]]*\] : (\S+)", out)
        if not m:
            raise Px4Error(f"param {name} not found: {out.strip()}")
        return m.group(1)

    def keep(self, dest_dir: Path) -> Path:
        """Stop PX4 now and keep its working dir (log, ULog, parameters) in ``dest_dir``;
        returns where it is."""
        self.keep_workdir = True
        self.keep_in = Path(dest_dir)
        self.close()
        return self.workdir

    def close(self) -> None:
        if self._closed:  # stopped already (kept by a failed test): the pid may be reused by now
            return
        self._closed = True
        try:
            self.truth.close()
        finally:
            stop_group(self.proc, term_timeout_s=10.0)
            if self._lock_fd is not None:
                os.close(self._lock_fd)  # releases the flock
                self._lock_fd = None
            if self._owns_workdir and not self.keep_workdir:
                shutil.rmtree(self.workdir, ignore_errors=True)
            elif self._owns_workdir and self.keep_in is not None and self.workdir.parent != self.keep_in:
                self._move_workdir(self.keep_in)
            # PX4's posix server socket for this instance, should PX4 not have removed it
            try:
                os.unlink(f"/tmp/px4-sock-{self.instance}")
            except OSError:
                pass

    def _move_workdir(self, dest_dir: Path) -> None:
        try:
            dest_dir.mkdir(parents=True, exist_ok=True)
            moved = Path(shutil.move(str(self.workdir), str(dest_dir / self.workdir.name)))
        except OSError:
            return  # left where it was: the report names that path
        self.workdir, self.log_path = moved, moved / "px4.log"

    def __enter__(self) -> "Px4Sitl":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def start_px4(params: Mapping[str, float | int] | None = None, *, run_sh: Path | None = None,
              workdir: Path | None = None, wait_armable: bool = True, gt_rate_hz: int = 100,
              preferred_instance: int | None = None, heartbeat_rate_hz: int = 20,
              keep_in: Path | None = None, held_lock: tuple[int, int] | None = None) -> Px4Sitl:
    """Start PX4 SITL on a free instance and wait until it is up (and armable, by default:
    commander's "Ready for takeoff!"). PX4's HEARTBEAT on the ground-truth link (its reported
    mode, ``Truth.mode``) is raised to ``heartbeat_rate_hz`` (PX4: 1 Hz), so a mode change is seen
    within 1/rate s; the onboard link the daemon uses is untouched. Raises Px4Error with the log tail when it does not come up
    (its working dir kept, in ``keep_in`` when given, and named in the error)."""
    exe = run_sh or find_run_sh()
    if exe is None:
        raise Px4Error(HOW_TO_GET)
    # held_lock: (instance, lock fd) kept across a restart (Px4Sitl.hold_lock), so no other run can
    # take the instance while its old ports (a relay, a daemon) are still bound
    instance, lock_fd = held_lock if held_lock is not None else allocate_instance(preferred_instance)
    owns = workdir is None
    try:
        wd = Path(tempfile.mkdtemp(prefix=f"offboardd-px4-{instance}-")) if workdir is None else Path(workdir)
        wd.mkdir(parents=True, exist_ok=True)
        cmd = [str(exe), "-i", str(instance), "-w", str(wd)]
        for name, value in (params or {}).items():
            cmd += ["-p", f"{name}={value}"]
        env = dict(os.environ, GT_RATE_HZ=str(gt_rate_hz))
        with open(wd / "px4.log", "wb") as log:
            proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                    start_new_session=True, env=env)
    except BaseException:
        os.close(lock_fd)
        raise
    px4 = Px4Sitl(proc, instance, lock_fd, wd, owns, keep_in=Path(keep_in) if keep_in is not None else None)
    px4.boot_params = dict(params or {})
    try:
        px4.wait_log(re.escape(READY_LINE))
        if heartbeat_rate_hz:
            # PX4 sends its mode in a 1 Hz HEARTBEAT; judging a time to Hold needs it finer.
            px4.shell("mavlink", "stream", "-r", str(heartbeat_rate_hz), "-s", "HEARTBEAT",
                      "-u", str(px4.ports.truth_px4))
        if wait_armable:
            px4.wait_log(re.escape(ARMABLE_LINE))
        px4.truth.truth()  # ground truth flows
    except Px4Error as exc:
        px4.keep_workdir = True
        px4.close()
        raise Px4Error(f"{exc}\nPX4 working dir kept: {px4.workdir}") from exc
    except BaseException:
        px4.keep_workdir = True
        px4.close()
        raise
    return px4
