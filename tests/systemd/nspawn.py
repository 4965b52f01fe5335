"""A real systemd for the unit tests: a minimal Debian booted with systemd-nspawn.

The host running the tests need not run systemd; a container can. Parts, each built once and
reused:

- the root file system: ``mmdebstrap --variant=minbase`` of Debian bookworm with systemd, dbus,
  python3 and python3-venv, from the mirror apt uses on this machine, cached under
  $OFFBOARDD_TEST_CACHE (default /var/cache/offboardd-tests) as ``rootfs-KEY``, KEY a hash of
  what went into it. Built into a temporary directory and renamed, under a file lock, so two
  test processes never both build it and nobody ever sees half a tree.
- the wheelhouse: the project's dependencies (and the build backend) as wheels, ``pip wheel``
  on the host (the container has no network), cached as ``wheels-KEY`` the same way.
- /opt/offboardd: the README's own install lines (``python3 -m venv /opt/offboardd`` and
  ``pip install .`` from a copy of the source tree, offline from the wheelhouse) run inside a
  container, into a host directory, cached as ``venv-KEY`` (KEY includes a hash of the source
  tree, so a changed daemon gets a new venv). Test containers bind it read-only at
  /opt/offboardd, where ProtectSystem=strict would make it read-only for the service anyway.

A test container boots that root file system with ``--volatile=overlay`` (a tmpfs over the
cached tree: nothing a test does survives it), its own network namespace (its loopback is
private: ports cannot collide with anything outside), the unified cgroup hierarchy (like a
Raspberry Pi OS Bookworm host; under this host's hybrid v1 set-up systemd cannot enforce
DevicePolicy) and the bpf() system call allowed (systemd's DevicePolicy is a BPF program on
cgroup v2; nspawn's default seccomp filter refuses bpf()). Commands run inside with ``nsenter``
into the container's PID 1 namespaces. Sockets the test opens inside the container's network
namespace (``Container.netns()``) reach the simulator's control channel on the container's
loopback; the daemon's Unix socket is reached through /proc/PID/root.
"""

from __future__ import annotations

import contextlib
import ctypes
import fcntl
import glob
import hashlib
import json
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path
from typing import Any, Iterator

REPO = Path(__file__).resolve().parents[2]
CACHE = Path(os.environ.get("OFFBOARDD_TEST_CACHE", "/var/cache/offboardd-tests"))
SUITE = "bookworm"
VARIANT = "minbase"
PACKAGES = ("systemd", "systemd-sysv", "dbus", "python3", "python3-venv")
DEFAULT_MIRROR = "http://deb.debian.org/debian"
# the tree the README's "git clone" gives: what `pip install .` and the install lines read
SOURCE_PARTS = ("pyproject.toml", "README.md", "daemon", "config", "systemd")
CONTAINER_PATH = "/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin"
BOOT_TIMEOUT_S = 120.0  # wall bound for a boot to reach "running" (under a second when idle)
KEEP_VENVS = 3  # most recent venv-*/src-* trees kept in the cache (others pruned when unused)

GET_IT = "run as root with systemd-nspawn and mmdebstrap (apt-get install systemd-container mmdebstrap)"


class ContainerError(RuntimeError):
    pass


# ------------------------------------------------------------------------------ availability
def why_unavailable() -> str | None:
    """None when a container can be booted here; else one line saying what is missing."""
    if sys.platform != "linux":
        return f"needs Linux: {GET_IT}"
    if os.geteuid() != 0:
        return f"needs root to boot a container: {GET_IT}"
    missing = [t for t in ("systemd-nspawn", "mmdebstrap", "nsenter") if shutil.which(t) is None]
    if missing:
        return f"{', '.join(missing)} not installed: {GET_IT}"
    r = subprocess.run(["unshare", "--mount", "--pid", "--net", "--uts", "--ipc", "--fork", "true"],
                       capture_output=True, text=True, timeout=30)
    if r.returncode != 0:
        return f"cannot create namespaces here ({r.stderr.strip() or r.returncode}): {GET_IT} on a host that allows them"
    return None


# ------------------------------------------------------------------------------ small tools
@contextlib.contextmanager
def file_lock(path: Path, shared: bool = False) -> Iterator[int]:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_SH if shared else fcntl.LOCK_EX)
        yield fd
    finally:
        os.close(fd)


def _key(*parts: Any) -> str:
    return hashlib.sha256(json.dumps(parts, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _remove_tree(path: Path) -> None:
    shutil.rmtree(path, ignore_errors=True)


def _sweep_stale_tmp(pattern: str) -> None:
    """Half-built trees of a killed build (``NAME.tmp-PID``, PID gone). Call under the lock."""
    for p in glob.glob(str(CACHE / pattern)):
        m = re.search(r"\.tmp-(\d+)$", p)
        if m:
            try:
                os.kill(int(m.group(1)), 0)
                continue  # its builder is alive
            except ProcessLookupError:
                pass
            except PermissionError:
                continue
        _remove_tree(Path(p))


def host_mirror(suite: str = SUITE) -> str:
    """The Debian mirror apt uses here for ``suite`` (deb822 .sources or one-line sources.list)."""
    files = sorted(glob.glob("/etc/apt/sources.list.d/*.sources")) + ["/etc/apt/sources.list"] + sorted(glob.glob("/etc/apt/sources.list.d/*.list"))
    for f in files:
        try:
            text = Path(f).read_text()
        except OSError:
            continue
        if f.endswith(".sources"):
            for stanza in re.split(r"\n\s*\n", text):
                fields = dict((k.strip().lower(), v.strip()) for k, _, v in (ln.partition(":") for ln in stanza.splitlines() if ":" in ln and not ln.startswith("#")))
                if "deb" in fields.get("types", "").split() and suite in fields.get("suites", "").split() and fields.get("enabled", "yes") != "no":
                    uri = fields.get("uris", "").split()
                    if uri and "security" not in uri[0]:
                        return uri[0]
        else:
            for ln in text.splitlines():
                parts = re.sub(r"\[[^]]*\]", "", ln).split()
                if len(parts) >= 3 and parts[0] == "deb" and parts[2] == suite and "security" not in parts[1]:
                    return parts[1]
    return DEFAULT_MIRROR


# ------------------------------------------------------------------------------ root file system
def rootfs() -> Path:
    """The cached Debian root file system, built on first use (about a minute, 260 MB)."""
    mirror = host_mirror()
    key = _key("rootfs-v1", SUITE, VARIANT, PACKAGES, mirror)
    final = CACHE / f"rootfs-{key}"
    if (final / "usr/lib/systemd/systemd").exists():
        return final
    with file_lock(CACHE / ".build.lock"):
        if (final / "usr/lib/systemd/systemd").exists():
            return final  # another test process built it while we waited
        _sweep_stale_tmp("rootfs-*.tmp-*")
        tmp = CACHE / f"rootfs-{key}.tmp-{os.getpid()}"
        _remove_tree(tmp)
        log = CACHE / f"rootfs-{key}.log"
        cmd = ["mmdebstrap", f"--variant={VARIANT}", "--include=" + ",".join(PACKAGES), SUITE, str(tmp), mirror]
        with open(log, "w") as out:
            r = subprocess.run(cmd, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, timeout=1800)
        if r.returncode != 0 or not (tmp / "usr/lib/systemd/systemd").exists():
            _remove_tree(tmp)
            raise ContainerError(f"{shlex.join(cmd)} failed ({r.returncode}):\n{log.read_text()[-3000:]}")
        os.rename(tmp, final)
        return final


def container_python(root: Path) -> str:
    """'3.11' for the rootfs' python3."""
    target = os.readlink(root / "usr/bin/python3")
    m = re.search(r"python(\d+\.\d+)", target)
    if not m:
        raise ContainerError(f"cannot tell the container's python version from {target!r}")
    return m.group(1)


# ------------------------------------------------------------------------------ wheelhouse
def _requirements() -> list[str]:
    meta = tomllib.loads((REPO / "pyproject.toml").read_text())
    return sorted(meta["project"]["dependencies"]) + sorted(meta["build-system"]["requires"])


def wheelhouse(root: Path) -> Path:
    """Wheels of the dependencies and of the build backend, for an offline ``pip install .``."""
    pyver = container_python(root)
    host = f"{sys.version_info.major}.{sys.version_info.minor}"
    if host != pyver:
        # pip on the host picks the wheels; they must fit the container's interpreter
        raise ContainerError(f"the tests run on Python {host}, the container has {pyver}: run the suite with python{pyver}")
    reqs = _requirements()
    key = _key("wheels-v1", reqs, pyver, os.uname().machine)
    final = CACHE / f"wheels-{key}"
    if (final / ".complete").exists():
        return final
    with file_lock(CACHE / ".build.lock"):
        if (final / ".complete").exists():
            return final
        _sweep_stale_tmp("wheels-*.tmp-*")
        tmp = CACHE / f"wheels-{key}.tmp-{os.getpid()}"
        _remove_tree(tmp)
        tmp.mkdir(parents=True)
        cmd = [sys.executable, "-m", "pip", "wheel", "-q", "--disable-pip-version-check", "-w", str(tmp), *reqs]
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=1800, stdin=subprocess.DEVNULL)
        if r.returncode != 0:
            _remove_tree(tmp)
            raise ContainerError(f"{shlex.join(cmd)} failed ({r.returncode}):\n{r.stderr[-3000:]}")
        (tmp / ".complete").write_text("\n".join(reqs) + "\n")
        os.rename(tmp, final)
        return final


# ------------------------------------------------------------------------------ source tree
def _source_files(parts: tuple[str, ...] = SOURCE_PARTS, base: Path = REPO) -> list[Path]:
    out: list[Path] = []
    for part in parts:
        p = base / part
        if p.is_file():
            out.append(p)
        else:
            out += sorted(f for f in p.rglob("*") if f.is_file() and "__pycache__" not in f.parts and not f.name.endswith((".pyc", ".pyo")))
    return out


def package_hash(src: Path) -> str:
    """What /opt/offboardd depends on: the package and its metadata (not the units or the docs)."""
    h = hashlib.sha256()
    for f in _source_files(("pyproject.toml", "daemon"), src):
        h.update(str(f.relative_to(src)).encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()[:16]


def copy_source(dest: Path) -> Path:
    """The tree a `git clone` of this working tree gives (what the install lines read)."""
    for f in _source_files():
        rel = f.relative_to(REPO)
        (dest / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(f, dest / rel)
    return dest


# ------------------------------------------------------------------------------ README
README_SECTION = "## Install on a Raspberry Pi"


def readme_install_lines(readme: str | None = None) -> list[str]:
    """The commands of the README's Raspberry Pi install block, in order, comments removed."""
    text = readme if readme is not None else (REPO / "README.md").read_text()
    start = text.index(README_SECTION)
    block = re.search(r"```sh\n(.*?)```", text[start:], re.S)
    if not block:
        raise ContainerError(f"no ```sh block under {README_SECTION!r} in README.md")
    lines = []
    for ln in block.group(1).splitlines():
        ln = re.sub(r"(^|\s+)#\s.*$", "", ln).strip()
        if ln:
            lines.append(ln)
    return lines


def readme_stages(lines: list[str]) -> tuple[list[str], list[str]]:
    """(up to and including ``pip install .``, the rest): the first stage builds /opt/offboardd
    once per source tree, the second runs in every test container."""
    for i, ln in enumerate(lines):
        if re.search(r"\bpip install \.", ln):
            return lines[: i + 1], lines[i + 1:]
    raise ContainerError("the README's install block has no `pip install .` line")


def as_run_here(line: str, user: str = "pilot") -> tuple[str, str]:
    """One README line -> (the command run in the container, why it differs; '' when literal).

    The container is root already, has no network, no editor and no person logged in: those
    four lines are stood in for, every other line runs as written without its ``sudo``."""
    cmd = re.sub(r"(^|&&\s*)sudo\s+", r"\1", line)
    if re.match(r"apt(-get)? install\b", cmd):
        pkgs = [p for p in cmd.split()[2:] if not p.startswith("-")]
        have = [p for p in pkgs if p in PACKAGES]
        return f"dpkg -s {' '.join(have)} >/dev/null", f"no network in the container: {', '.join(have)} are in its root file system ({', '.join(sorted(set(pkgs) - set(have))) or 'nothing else'} not needed: the clone is a copy)"
    if cmd.startswith("git clone "):
        return "cp -a /src offboardd && cd offboardd", "the clone is a copy of this source tree (bind-mounted at /src)"
    if cmd.startswith("sudoedit "):
        return "", "the edit: the test sets connection.url to its simulated vehicle"
    if re.match(r"journalctl .*-f\b", cmd):
        return cmd.replace(" -f", " --no-pager"), "-f never returns"
    if "$USER" in cmd:
        return cmd.replace('"$USER"', user).replace("$USER", user), f"the person logged in is the test user {user!r}"
    if cmd.startswith("/opt/offboardd/bin/offboardd ctl"):
        return f"runuser -u {user} -- {cmd}", f"as {user}, logged in again (a new login has the new group)"
    return cmd, ""


# ------------------------------------------------------------------------------ /opt/offboardd
def _prune_venvs(keep: Path) -> None:
    """Delete old venv-* trees nobody uses (a user holds a shared lock on NAME.lock)."""
    trees = sorted((p for p in CACHE.glob("venv-*") if p.is_dir() and ".tmp-" not in p.name), key=lambda p: p.stat().st_mtime, reverse=True)
    for p in trees[KEEP_VENVS:]:
        if p == keep:
            continue
        lock = CACHE / f"{p.name}.lock"
        fd = os.open(lock, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            continue
        try:
            _remove_tree(p)
            for f in (CACHE / f"{p.name}.log", lock):
                with contextlib.suppress(OSError):
                    os.unlink(f)
        finally:
            os.close(fd)


class Installed:
    """What the README's first install stage made: /opt/offboardd (``venv``), from ``src``."""

    def __init__(self, root: Path, wheels: Path, venv: Path, src: Path, log: str) -> None:
        self.root, self.wheels, self.venv, self.src, self.log = root, wheels, venv, src, log
        self._lock_fd: int | None = None

    def hold(self) -> None:
        """Keep the pruner of another run away while this run uses the venv."""
        fd = os.open(CACHE / f"{self.venv.name}.lock", os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        fcntl.flock(fd, fcntl.LOCK_SH)
        self._lock_fd = fd

    def release(self) -> None:
        if self._lock_fd is not None:
            os.close(self._lock_fd)
            self._lock_fd = None


def install_stage_a(root: Path, wheels: Path, src: Path, workdir: Path) -> Installed:
    """/opt/offboardd from the README's first stage run in a container, cached per (rootfs,
    wheels, package sources, those README lines). ``src``: a copy of the tree (copy_source)."""
    stage_a, _ = readme_stages(readme_install_lines((src / "README.md").read_text()))
    key = _key("venv-v2", root.name, wheels.name, package_hash(src), stage_a)
    final, logf = CACHE / f"venv-{key}", CACHE / f"venv-{key}.log"

    def done() -> Installed:
        inst = Installed(root, wheels, final, src, logf.read_text() if logf.exists() else "")
        inst.hold()
        os.utime(final)
        return inst

    if (final / ".complete").exists():
        return done()
    with file_lock(CACHE / ".build.lock"):
        if (final / ".complete").exists():
            return done()
        _sweep_stale_tmp("venv-*.tmp-*")
        tmp = CACHE / f"venv-{key}.tmp-{os.getpid()}"
        _remove_tree(tmp)
        tmp.mkdir(parents=True)
        script = ["set -ex", "cd /root"]
        notes = []
        for ln in stage_a:
            cmd, why = as_run_here(ln)
            script.append(cmd)
            notes.append(f"# README: {ln}" + (f"\n#   here: {cmd}   ({why})" if why else ""))
        box = Container(root, workdir, name=f"obd-install-{os.getpid()}",
                        binds_ro={wheels: "/wheelhouse", src: "/src"}, binds_rw={tmp: "/opt/offboardd"})
        try:
            box.start()
            r = box.run("\n".join(script), env={"PIP_NO_INDEX": "1", "PIP_FIND_LINKS": "/wheelhouse",
                                                "PIP_DISABLE_PIP_VERSION_CHECK": "1"}, check=False, timeout=1800)
            log = "\n".join(notes) + "\n\n" + r.stdout + r.stderr
            if r.returncode != 0:
                raise ContainerError(f"the README's install lines failed in the container ({r.returncode}):\n{log[-6000:]}")
            v = box.run("/opt/offboardd/bin/offboardd --version", check=False)
            if v.returncode != 0:
                raise ContainerError(f"/opt/offboardd/bin/offboardd --version failed: {v.stdout}{v.stderr}")
        except BaseException:
            box.stop()
            _remove_tree(tmp)
            raise
        box.stop()
        logf.write_text(log)
        (tmp / ".complete").write_text(key + "\n")
        os.rename(tmp, final)
        inst = done()
        _prune_venvs(final)
        return inst


# ------------------------------------------------------------------------------ network namespace
_libc = ctypes.CDLL(None, use_errno=True)
CLONE_NEWNET = 0x40000000


@contextlib.contextmanager
def in_netns(pid: int) -> Iterator[None]:
    """Sockets created inside this block live in process ``pid``'s network namespace (this
    thread only; they stay there when the block ends)."""
    own = os.open("/proc/thread-self/ns/net", os.O_RDONLY | os.O_CLOEXEC)
    try:
        target = os.open(f"/proc/{pid}/ns/net", os.O_RDONLY | os.O_CLOEXEC)
        try:
            if _libc.setns(target, CLONE_NEWNET) != 0:
                e = ctypes.get_errno()
                raise OSError(e, f"setns into the network namespace of {pid}: {os.strerror(e)}")
        finally:
            os.close(target)
        try:
            yield
        finally:
            if _libc.setns(own, CLONE_NEWNET) != 0:  # never carry on in the container's namespace
                os._exit(70)
    finally:
        os.close(own)


# ------------------------------------------------------------------------------ container
_LIVE: set["Container"] = set()


def _pdeathsig() -> None:
    # the container halts if the test process dies without cleaning up (SIGTERM = halt)
    PR_SET_PDEATHSIG = 1
    _libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)


class Container:
    """One booted container. ``start()``, ``run(...)``, ``stop()`` (always, also on failure)."""

    def __init__(self, root: Path, workdir: Path, name: str, binds_ro: dict[Path, str] | None = None,
                 binds_rw: dict[Path, str] | None = None) -> None:
        self.root = root
        self.workdir = Path(workdir)
        self.name = name
        self.binds_ro = binds_ro or {}
        self.binds_rw = binds_rw or {}
        self.proc: subprocess.Popen[bytes] | None = None
        self.leader = 0
        self.console = self.workdir / f"{name}.console"

    # -- life cycle ---------------------------------------------------------------------------
    def start(self) -> "Container":
        self.workdir.mkdir(parents=True, exist_ok=True)
        cmd = ["systemd-nspawn", "--quiet", "-D", str(self.root), "-M", self.name, "--boot", "--register=no",
               "--keep-unit", "--private-network", "--volatile=overlay", "--console=pipe",
               "--system-call-filter=bpf", "--resolv-conf=off", "--timezone=off", "--link-journal=no"]
        cmd += [f"--bind-ro={h}:{c}" for h, c in self.binds_ro.items()]
        cmd += [f"--bind={h}:{c}" for h, c in self.binds_rw.items()]
        env = dict(os.environ, SYSTEMD_NSPAWN_UNIFIED_HIERARCHY="1")
        with open(self.console, "wb") as out:
            self.proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT,
                                         env=env, start_new_session=True, preexec_fn=_pdeathsig)
        _LIVE.add(self)
        try:
            self._wait_booted()
        except BaseException:
            self.stop()
            raise
        return self

    def _wait_booted(self) -> None:
        assert self.proc is not None
        deadline = time.monotonic() + BOOT_TIMEOUT_S
        while not self.leader:
            if self.proc.poll() is not None:
                raise ContainerError(f"systemd-nspawn exited with {self.proc.returncode}:\n{self.console_tail()}")
            # nspawn's first child forks the container's PID 1 and exits: wait for systemd itself
            try:
                kids = Path(f"/proc/{self.proc.pid}/task/{self.proc.pid}/children").read_text().split()
            except OSError:
                kids = []
            for k in kids:
                try:
                    if Path(f"/proc/{k}/comm").read_text().strip() == "systemd":
                        self.leader = int(k)
                except OSError:
                    pass
            if self.leader:
                break
            if time.monotonic() > deadline:
                raise ContainerError(f"no container PID 1 after {BOOT_TIMEOUT_S} s:\n{self.console_tail()}")
            time.sleep(0.05)
        state = ""
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise ContainerError(f"systemd-nspawn exited with {self.proc.returncode}:\n{self.console_tail()}")
            r = self.run("systemctl is-system-running", check=False, timeout=30)
            state = r.stdout.strip() or r.stderr.strip()
            if state in ("running", "degraded"):
                if state == "degraded":
                    failed = self.run("systemctl --failed --no-legend --plain", check=False).stdout
                    raise ContainerError(f"the container booted degraded; failed units:\n{failed}")
                return
            time.sleep(0.1)
        raise ContainerError(f"container not running after {BOOT_TIMEOUT_S} s (state {state!r}):\n{self.console_tail()}")

    def stop(self) -> None:
        """Halt the container (SIGTERM to nspawn = clean shutdown), SIGKILL after a bound."""
        p = self.proc
        if p is None:
            return
        if p.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                p.send_signal(signal.SIGTERM)
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(p.pid, signal.SIGKILL)
                with contextlib.suppress(ProcessLookupError):
                    os.kill(self.leader, signal.SIGKILL)
                p.wait(timeout=30)
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(p.pid, signal.SIGKILL)  # anything of ours left in its process group
        self.proc = None
        _LIVE.discard(self)

    def __enter__(self) -> "Container":
        return self.start()

    def __exit__(self, *exc: Any) -> None:
        self.stop()

    def console_tail(self, n: int = 60) -> str:
        try:
            return "\n".join(self.console.read_text(errors="replace").splitlines()[-n:])
        except OSError:
            return ""

    # -- commands -----------------------------------------------------------------------------
    def _cmd(self, cmd: str | list[str], user: str | None, env: dict[str, str] | None) -> list[str]:
        base = {"PATH": CONTAINER_PATH, "HOME": "/root", "LANG": "C.UTF-8", "SYSTEMD_PAGER": "", "SYSTEMD_COLORS": "0",
                "TERM": "dumb", **(env or {})}
        argv = ["bash", "-c", cmd] if isinstance(cmd, str) else list(cmd)
        if user:
            argv = ["runuser", "-u", user, "--"] + argv
        return ["nsenter", "-t", str(self.leader), "-a", "env", "-i"] + [f"{k}={v}" for k, v in base.items()] + argv

    def run(self, cmd: str | list[str], *, user: str | None = None, check: bool = True, timeout: float = 120,
            env: dict[str, str] | None = None, input: str | None = None) -> subprocess.CompletedProcess[str]:
        """Run in the container (as root, or as ``user``); a str goes to bash -c."""
        if not self.leader:
            raise ContainerError("container not started")
        r = subprocess.run(self._cmd(cmd, user, env), capture_output=True, text=True, timeout=timeout,
                           input=input, stdin=None if input is not None else subprocess.DEVNULL)
        if check and r.returncode != 0:
            raise ContainerError(f"in the container: {cmd!r} exited {r.returncode}\nstdout:\n{r.stdout[-4000:]}\nstderr:\n{r.stderr[-4000:]}")
        return r

    def popen(self, cmd: str | list[str], *, user: str | None = None) -> subprocess.Popen[str]:
        return subprocess.Popen(self._cmd(cmd, user, None), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                stdin=subprocess.DEVNULL, text=True)

    def path(self, inside: str) -> str:
        """A host path reaching ``inside`` in the container's file system."""
        return f"/proc/{self.leader}/root{inside}"

    def write(self, inside: str, text: str, mode: int = 0o644) -> None:
        p = Path(self.path(inside))
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
        os.chmod(p, mode)

    def read(self, inside: str) -> str:
        return Path(self.path(inside)).read_text()

    def netns(self) -> contextlib.AbstractContextManager[None]:
        return in_netns(self.leader)

    # -- systemd ------------------------------------------------------------------------------
    def show(self, unit: str, *props: str) -> dict[str, str]:
        """``systemctl show``; a property listed several times (DeviceAllow) has its values joined by newlines."""
        out = self.run(["systemctl", "show", unit, *[f"--property={p}" for p in props]]).stdout
        shown: dict[str, str] = {}
        for ln in out.splitlines():
            if "=" in ln:
                k, v = ln.split("=", 1)
                shown[k] = f"{shown[k]}\n{v}" if k in shown else v
        return shown

    def journal(self, *args: str) -> str:
        return self.run(["journalctl", "--no-pager", *args], check=False, timeout=60).stdout

    def journal_json(self, *args: str) -> list[dict[str, Any]]:
        out = self.run(["journalctl", "--no-pager", "-o", "json", *args], check=False, timeout=60).stdout
        return [json.loads(ln) for ln in out.splitlines() if ln.strip()]


def stop_all() -> None:
    for c in list(_LIVE):
        c.stop()
