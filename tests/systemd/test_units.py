"""The systemd units: `systemd-analyze verify`, the security rating, and the directives issue 5 asks for."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from daemon.config import load_config, socket_path

REPO = Path(__file__).resolve().parents[2]
UNITS = {"offboardd.service": "offboardd.service", "offboardd@.service": "offboardd@2.service"}
SYSTEMD_ANALYZE = shutil.which("systemd-analyze") or "/usr/bin/systemd-analyze"
EXEC = "/opt/offboardd/bin/offboardd"


def parse_unit(text: str) -> dict[str, list[str]]:
    """KEY -> values, all sections merged (the keys used here are unique across sections)."""
    out: dict[str, list[str]] = {}
    for line in text.splitlines():
        line = line.strip()
        if not line or line.startswith(("#", ";", "[")):
            continue
        key, _, value = line.partition("=")
        out.setdefault(key.strip(), []).append(value.strip())
    return out


def one(unit: dict[str, list[str]], key: str) -> str:
    assert key in unit, f"{key}= missing"
    return unit[key][-1]


@pytest.fixture(scope="module")
def analyze() -> str:
    if not os.path.exists(SYSTEMD_ANALYZE):
        pytest.fail("systemd-analyze is not installed (.ci/run installs systemd)")
    return SYSTEMD_ANALYZE


@pytest.fixture
def installed(tmp_path):
    """Copies of the units whose ExecStart points at an executable that exists (verify needs one)."""
    exe = tmp_path / "bin" / "offboardd"
    exe.parent.mkdir()
    exe.write_text("#!/bin/sh\nexit 0\n")
    exe.chmod(0o755)
    out = {}
    for src, name in UNITS.items():
        text = (REPO / "systemd" / src).read_text()
        assert EXEC in text
        (tmp_path / name).write_text(text.replace(EXEC, str(exe)))
        out[src] = tmp_path / name
    return out


@pytest.mark.parametrize("src", list(UNITS))
def test_systemd_analyze_verify_passes(analyze, installed, src):
    unit = installed[src]
    r = subprocess.run([analyze, "verify", str(unit)], capture_output=True, text=True, timeout=120, cwd=unit.parent)
    complaints = [ln for ln in (r.stdout + r.stderr).splitlines() if unit.name in ln or "offboardd" in ln]
    assert r.returncode == 0, r.stdout + r.stderr
    assert complaints == []  # verify exits 0 on unknown keys and bad values; it only warns


def test_verify_catches_a_broken_unit(analyze, installed):
    """The check above is not vacuous: a typo and a bad value are reported."""
    unit = installed["offboardd.service"]
    unit.write_text(unit.read_text().replace("Type=notify", "Type=notifyy\nRestartt=always"))
    r = subprocess.run([analyze, "verify", str(unit)], capture_output=True, text=True, timeout=120, cwd=unit.parent)
    out = r.stdout + r.stderr
    assert "notifyy" in out and "Restartt" in out


SCORE_RE = re.compile(r"Overall exposure level for \S+: (\d+\.\d)")


@pytest.mark.parametrize("src", list(UNITS))
def test_security_rating_is_ok_and_quoted_correctly(analyze, installed, src):
    unit = installed[src]
    r = subprocess.run([analyze, "security", "--offline=yes", "--no-pager", str(unit)], capture_output=True,
                       text=True, timeout=120, cwd=unit.parent)
    if "--offline" in r.stderr and "unrecognized" in r.stderr:
        pytest.skip("this systemd-analyze has no --offline (systemd < 250)")
    m = SCORE_RE.search(r.stdout + r.stderr)
    assert m, r.stdout + r.stderr
    score = float(m.group(1))
    print(f"systemd-analyze security {src}: {score}")
    assert score < 5.0  # "OK" or better (systemd: < 5.0 is OK, < 2.0 SAFE)
    quoted = re.search(r"--offline=yes\): (\d+\.\d) ", (REPO / "systemd" / src).read_text())
    assert quoted and float(quoted.group(1)) == score, "update the score quoted in the unit's header comment"


@pytest.mark.parametrize("src", list(UNITS))
def test_unit_has_the_directives_issue_5_asks_for(src):
    u = parse_unit((REPO / "systemd" / src).read_text())
    assert one(u, "Type") == "notify"
    assert float(one(u, "WatchdogSec")) > 0
    assert one(u, "Restart") == "on-failure"
    assert int(one(u, "StartLimitBurst")) >= 1 and int(one(u, "StartLimitIntervalSec")) > 0
    assert one(u, "ExecReload") == '/bin/sh -c "kill -HUP ${MAINPID}"'  # SIGHUP (no /bin/kill on a minimal Debian)
    assert one(u, "User") == "offboardd"
    assert one(u, "SupplementaryGroups") == "dialout"
    assert one(u, "NotifyAccess") == "main"
    for key, value in {"ProtectSystem": "strict", "ProtectHome": "yes", "NoNewPrivileges": "yes",
                       "PrivateTmp": "yes", "CapabilityBoundingSet": "", "DevicePolicy": "closed",
                       "SystemCallArchitectures": "native", "LockPersonality": "yes",
                       "RestrictNamespaces": "yes", "RestrictSUIDSGID": "yes", "MemoryDenyWriteExecute": "yes"}.items():
        assert one(u, key) == value, key
    assert one(u, "RestrictAddressFamilies").split() == ["AF_UNIX", "AF_INET", "AF_INET6"]
    assert "@system-service" in u["SystemCallFilter"]
    allowed = {v.split()[0] for v in u["DeviceAllow"]}
    assert {"char-ttyS", "char-ttyAMA", "char-ttyACM", "char-ttyUSB"} <= allowed
    assert one(u, "ExecStart").startswith(EXEC + " run --config /etc/offboardd/")


def test_units_agree_with_config_and_ctl_on_paths():
    plain = parse_unit((REPO / "systemd" / "offboardd.service").read_text())
    inst = parse_unit((REPO / "systemd" / "offboardd@.service").read_text())
    assert one(plain, "ExecStart").endswith("--config /etc/offboardd/offboardd.yaml")
    assert one(inst, "ExecStart").endswith("--config /etc/offboardd/%i.yaml")  # its own config
    cfg = load_config(None)
    # RuntimeDirectory=X -> $RUNTIME_DIRECTORY=/run/X -> the socket the daemon serves
    plain_sock = socket_path(cfg, env={"RUNTIME_DIRECTORY": "/run/" + one(plain, "RuntimeDirectory")})
    assert plain_sock == "/run/offboardd/offboardd.sock" == socket_path(cfg, env={})  # ctl's default
    assert one(inst, "RuntimeDirectory") == "offboardd-%i"
    inst_sock = socket_path(cfg, env={"RUNTIME_DIRECTORY": "/run/offboardd-2"})
    r = subprocess.run([sys.executable, "-c",
                        "import argparse; from daemon.ctl import resolve_socket; "
                        "print(resolve_socket(argparse.Namespace(socket=None, instance='2'), env={}))"],
                       capture_output=True, text=True, timeout=60, cwd=REPO)
    assert r.stdout.strip() == inst_sock  # `offboardd ctl --instance 2` finds offboardd@2's socket
    assert one(inst, "StateDirectory") == "offboardd-%i"


def test_sysusers_file_creates_the_user_in_dialout():
    text = (REPO / "systemd" / "offboardd.sysusers.conf").read_text()
    lines = [ln.split() for ln in text.splitlines() if ln.strip() and not ln.startswith("#")]
    assert ["u", "offboardd"] == lines[0][:2]
    assert ["m", "offboardd", "dialout"] in lines


def test_mavsdk_and_numpy_survive_memory_deny_write_execute():
    """MemoryDenyWriteExecute=yes is only safe if mavsdk's ctypes callbacks and numpy run under W^X."""
    r = subprocess.run([sys.executable, str(Path(__file__).with_name("mdwe_probe.py"))], capture_output=True,
                       text=True, timeout=120, cwd=REPO)
    if r.returncode == 3:
        pytest.skip("kernel without PR_SET_MDWE (< 6.3): cannot check W^X here")
    assert r.returncode == 0, r.stdout + r.stderr
    assert "armed via subscription: False" in r.stdout
