"""The README's two commands: the test command is the one CI runs, and the install-and-demo
command works in a FRESH virtual environment (a copy of the source tree in a temp dir, nothing
from the shared venv), leaving a landed, disarmed vehicle and its log files.

The command is read from README.md, so this breaks when the README changes. pip may take a
minute or two (bounded generously); the demo itself bounds its flight in sim time."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SECTION = "## Two commands on a fresh machine"
INSTALL_TIMEOUT_S = 1200.0  # pip install into an empty venv + the demo, on a shared 2-core host


def fresh_machine_commands(readme: str) -> list[str]:
    """The command lines of the ```sh blocks in the 'Two commands' section."""
    start = readme.index(SECTION)
    end = readme.find("\n## ", start + len(SECTION))
    section = readme[start:end if end >= 0 else len(readme)]
    blocks = re.findall(r"```sh\n(.*?)```", section, flags=re.S)
    return [ln for b in blocks for ln in b.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]


def test_readme_test_command_is_what_ci_runs():
    cmds = fresh_machine_commands((ROOT / "README.md").read_text())
    ci_last = [ln for ln in (ROOT / ".ci/run").read_text().splitlines() if ln.strip()][-1]
    assert cmds[0] == ci_last, (cmds[0], ci_last)
    assert len(cmds) == 2 and "offboardd demo" in cmds[1], cmds


def _recorder_wired(src: Path) -> bool:
    """Whether this tree's daemon records ULog flight logs (the recorder used by the service)."""
    return any(re.search(r"FlightRecorder|from_log_config", p.read_text()) for p in (src / "daemon/service").glob("*.py"))


def _run_bounded(cmd: str, cwd: Path, env: dict[str, str], timeout_s: float) -> tuple[int, str]:
    """bash -c CMD in its own process group; the whole group is killed on timeout."""
    proc = subprocess.Popen(["bash", "-c", cmd], cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            stdin=subprocess.DEVNULL, start_new_session=True)
    try:
        out, _ = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, _ = proc.communicate()
        pytest.fail(f"{cmd!r} not done after {timeout_s:g} s:\n{out.decode(errors='replace')[-4000:]}")
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    return proc.returncode, out.decode(errors="replace")


@pytest.mark.timeout(INSTALL_TIMEOUT_S + 120)
def test_readme_install_and_demo_command_in_a_fresh_venv(tmp_path):
    cmd = fresh_machine_commands((ROOT / "README.md").read_text())[1]
    src = tmp_path / "offboardd"
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(
        ".git", ".venv", "*.egg-info", "__pycache__", ".pytest_cache", ".hypothesis", "offboardd-demo", "build", "dist"))
    env = {k: v for k, v in os.environ.items()
           if k not in ("VIRTUAL_ENV", "PYTHONPATH", "PYTHONHOME", "OFFBOARDD_SOCKET", "NOTIFY_SOCKET", "PYTHONSTARTUP")}
    venv_bin = os.environ.get("VIRTUAL_ENV")
    if venv_bin:  # `python3` must not be the shared venv's
        env["PATH"] = os.pathsep.join(p for p in env.get("PATH", "").split(os.pathsep) if not p.startswith(venv_bin))

    rc, out = _run_bounded(cmd, src, env, INSTALL_TIMEOUT_S)
    print(out[-3000:])
    assert rc == 0, f"{cmd!r} exited {rc}:\n{out[-4000:]}"
    assert (src / ".venv/bin/offboardd").exists()  # the fresh venv's entry point ran
    assert "landed and disarmed   yes" in out and "failsafes             none" in out

    demo = src / "offboardd-demo"
    summary = json.loads((demo / "summary.json").read_text())
    final = summary["final_truth"]  # the simulator's ground truth at the end
    assert summary["exit_code"] == 0
    assert summary["landed"] and summary["disarmed"] and not summary["crashed"]
    assert final["on_ground"] and not final["armed"] and not final["crashed"]
    assert summary["failsafes"] == []
    assert summary["max_tracking_error_m"] < 1.0 and summary["corner_miss_max_m"] < 1.0  # the square was flown

    # the log files: the daemon's JSON log of this flight ...
    events = [json.loads(ln) for ln in (demo / "daemon.log").read_text().splitlines() if ln.startswith("{")]
    names = [e.get("event") for e in events]
    assert "offboardd_started" in names and "offboardd_stopped" in names
    assert [e.get("command") for e in events if e.get("event") == "command"] == ["takeoff", "waypoints", "land"]
    assert (demo / "track.csv").stat().st_size > 1000
    assert (demo / "track.png").stat().st_size > 1000  # '.[plot]' installed matplotlib
    # ... and the ULog flight log with its plot, once the daemon records one
    if _recorder_wired(src):
        assert summary["flight_logs"], "the daemon records flight logs, but the demo left none"
        for p in summary["flight_logs"]:
            assert Path(p).stat().st_size > 0
        assert (demo / "flight.png").exists()
    else:
        print("NOTE: the daemon does not record ULog flight logs yet (recorder not wired); checked daemon.log only")
    shutil.rmtree(src / ".venv", ignore_errors=True)  # ~200 MB; kept when the test fails, for a look
