"""Refresh docs/BENCHMARKS.md in one command.

    .venv/bin/python bench/bench_docs.py            # the short component benches (others' scripts)
    .venv/bin/python bench/bench_docs.py --all      # + bench/runtime.py (60 s per rate, 10 min soak)
                                                         #   + bench/flight_quality.py (full set)

Each script runs as its own process, one after the other (never in parallel: they would load
each other); its output goes into its own marked section of docs/BENCHMARKS.md with the command,
the date and the load average before and after. bench/runtime.py and bench/flight_quality.py
write their own sections (``--write-docs``). Last line: ``bench_docs scripts=N failed=F``.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from bench import benchlib as B  # noqa: E402

PY = sys.executable
# (section, command, what it measures, owner's file)
COMPONENT = [
    ("controller_step", ["bench/controller_step.py", "--steps", "20000"], "one PositionController.update (us)"),
    ("sim_step", ["bench/sim_step.py", "--seconds", "10"], "one SimQuad.step, 4 ms of sim time (us)"),
    ("sim_realtime", ["bench/sim_realtime.py", "--seconds", "20"], "the simulated vehicle's real-time factor and CPU"),
    ("setpoint_path", ["bench/setpoint_path.py"], "setpoint path latency while commands hang"),
    ("flightlog_record", ["bench/flightlog_record.py", "--ticks", "20000"], "flight-log record_tick cost"),
    ("flightlog_replay", ["bench/flightlog_replay.py", "--ticks", "30000"], "flight-log load/replay/plot of a 10-min log"),
    ("sim_vs_px4", ["bench/sim_vs_px4.py"], "sihsim_quadx vs PX4 SITL recorded figures"),
]
HEADER = """# Benchmarks

Every figure here comes from a script under `bench/` that prints it (last line
`name key=value ...`) and writes its own section of this file; rerun them all with
`.venv/bin/python bench/bench_docs.py --all` (about 70 min: runtime 60 s per rate and a
10-min soak ~16 min, the full flight-quality set ~52 min), or one script with its own `--write-docs`.

The machine these were measured on has 2 cores shared with other engineers' test runs: the
load average is recorded with each figure, and the timing figures (jitter, latency, CPU) are
worse than on a quiet machine. They are to be rerun on a quieter machine."""


def run(section: str, argv: list[str], what: str, timeout_s: float) -> bool:
    cmd = [PY] + argv
    shown = ".venv/bin/python " + " ".join(argv)
    load0 = B.loadavg()
    t0 = time.monotonic()
    try:
        p = subprocess.run(cmd, cwd=B.REPO, capture_output=True, text=True, timeout=timeout_s,
                           env=dict(os.environ, PYTHONPATH=B.REPO))
        out, rc = p.stdout, p.returncode
        err = p.stderr
    except subprocess.TimeoutExpired as e:
        out = (e.stdout or b"").decode() if isinstance(e.stdout, bytes) else (e.stdout or "")
        rc, err = -1, f"timed out after {timeout_s} s"
    wall = time.monotonic() - t0
    lines = [ln for ln in out.splitlines() if ln.strip()]
    body = [f"## {section} ({what})", "", f"Command: `{shown}`", "",
            f"- date: {B.now_utc()}; wall {wall:.0f} s; load average before {load0}, after {B.loadavg()}", ""]
    if rc != 0:
        body += [f"**Failed** (exit {rc}): " + (err.strip().splitlines()[-1] if err.strip() else "no output"), ""]
    body += ["```"] + lines[-25:] + ["```"]
    B.write_section(section, "\n".join(body))
    print(lines[-1] if lines else f"{section}: no output (exit {rc})", flush=True)
    return rc == 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--all", action="store_true", help="also bench/runtime.py and the full bench/flight_quality.py")
    ap.add_argument("--only", nargs="*", help="sections to run (names as in the file)")
    args = ap.parse_args()
    B.write_section("header", HEADER + "\n\n" + B.machine_md({"load average when the refresh started": B.loadavg()}))
    todo = [c for c in COMPONENT if not args.only or c[0] in args.only]
    n = failed = 0
    for section, argv, what in todo:
        if not os.path.exists(os.path.join(B.REPO, argv[0])):
            continue
        n += 1
        failed += not run(section, argv, what, 900.0)
    if args.all or (args.only and "runtime" in args.only):
        n += 1
        failed += subprocess.call([PY, "bench/runtime.py", "--seconds", "60", "--soak-minutes", "10", "--write-docs"], cwd=B.REPO) != 0
    if args.all or (args.only and "flight_quality" in args.only):
        n += 1
        failed += subprocess.call([PY, "bench/flight_quality.py", "--write-docs"], cwd=B.REPO) != 0
    print(f"bench_docs scripts={n} failed={failed}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
