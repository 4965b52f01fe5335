"""Every ``offboardd ...`` command line in the README's shell blocks parses with today's command
line (subcommands and options exist, arguments have the right types), so a renamed option
breaks this test instead of a newcomer's first try. Parsing only: nothing is run."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

from daemon.cli import build_parser

ROOT = Path(__file__).resolve().parents[2]


def readme_offboardd_commands() -> list[list[str]]:
    text = (ROOT / "README.md").read_text()
    cmds = []
    for block in re.findall(r"```sh\n(.*?)```", text, flags=re.S):
        for line in block.splitlines():
            line = line.split("  #")[0].strip()
            for part in re.split(r"&&|;", line):
                words = shlex.split(part.strip().rstrip("&").strip()) if part.strip() else []
                while words and "=" in words[0] and not words[0].startswith("-"):
                    words = words[1:]  # VAR=value prefixes
                if words and words[0] in ("sudo",):
                    words = words[1:]
                if words and Path(words[0]).name == "offboardd":
                    if any("|" in w for w in words):
                        continue  # "hold | land | release": alternatives, each checked below
                    cmds.append(words[1:])
    return cmds


COMMANDS = readme_offboardd_commands()


def test_readme_has_the_commands_a_newcomer_needs():
    firsts = {c[0] for c in COMMANDS if c}
    assert {"demo", "run", "ctl", "sim", "check-config"} <= firsts, firsts
    assert ["demo"] in COMMANDS


@pytest.mark.parametrize("argv", COMMANDS, ids=[" ".join(c)[:60] for c in COMMANDS])
def test_readme_command_parses(argv):
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse: usage error (64) or --help (0)
        pytest.fail(f"offboardd {' '.join(argv)}: exit {exc.code}")
    assert getattr(args, "_main", None) is not None


@pytest.mark.parametrize("sub", ["hold", "land", "release"])
def test_readme_alternatives_parse(sub):
    assert build_parser().parse_args(["ctl", sub])._main is not None
