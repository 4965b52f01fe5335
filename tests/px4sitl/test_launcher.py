"""The launcher keeps a failed PX4's working dir where the person after the run can find it
(pytest's tmp_path in the test tier, outside the run's temp dir that is emptied at its end) and
says where. No real PX4 needed: a stand-in run.sh and a stand-in process."""

from __future__ import annotations

import subprocess
import tempfile
from pathlib import Path

import pytest

from daemon.px4sitl.launcher import Px4Error, Px4Sitl, allocate_instance, start_px4


def _ours_in_tmp() -> list[Path]:
    return sorted(Path(tempfile.gettempdir()).glob("offboardd-px4-*"))


def test_a_px4_that_fails_to_start_keeps_its_dir_in_keep_in_and_names_it(tmp_path: Path) -> None:
    run_sh = tmp_path / "run.sh"
    run_sh.write_text("#!/bin/sh\necho 'ERROR [px4] stand-in: no SIH today'\nexit 3\n")
    run_sh.chmod(0o755)
    before = _ours_in_tmp()
    with pytest.raises(Px4Error) as err:
        start_px4(run_sh=run_sh, keep_in=tmp_path / "kept", heartbeat_rate_hz=0)
    kept = sorted((tmp_path / "kept").glob("offboardd-px4-*"))
    assert len(kept) == 1, kept
    assert f"PX4 working dir kept: {kept[0]}" in str(err.value) and "no SIH today" in str(err.value)
    assert "no SIH today" in (kept[0] / "px4.log").read_text()
    assert _ours_in_tmp() == before  # nothing of it left in the run's temp dir


def test_keep_stops_px4_and_moves_its_working_dir(tmp_path: Path) -> None:
    instance, lock_fd = allocate_instance()
    workdir = Path(tempfile.mkdtemp(prefix=f"offboardd-px4-{instance}-"))
    (workdir / "px4.log").write_text("INFO  [px4] stand-in log\n")
    proc = subprocess.Popen(["sleep", "60"], start_new_session=True, stdin=subprocess.DEVNULL)
    px4 = Px4Sitl(proc, instance, lock_fd, workdir, owns_workdir=True)
    try:
        where = px4.keep(tmp_path)
        assert where == tmp_path / workdir.name and px4.workdir == where and px4.log_path == where / "px4.log"
        assert proc.poll() is not None and not workdir.exists()
        assert "stand-in log" in px4.log_tail()
        px4.close()  # again (the pool closes a kept instance later): nothing happens
        assert where.exists()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
        px4.close()
