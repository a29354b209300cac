"""`pdimpact --version`, and help that shows defaults and examples that the parser accepts."""
from __future__ import annotations

import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

import engine
from pdimpact.cli import EXAMPLES, build_parser

ROOT = Path(__file__).resolve().parents[2]
SUBCOMMANDS = ("simulate", "sweep", "validate", "scene", "serve", "bench")


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pdimpact.cli", *args], capture_output=True, text=True,
                          timeout=120, cwd=ROOT)


def test_version_prints_the_engine_version():
    done = run_cli("--version")
    assert done.returncode == 0, done.stderr
    assert done.stdout == f"pdimpact {engine.__version__}\n"
    assert re.fullmatch(r"\d+\.\d+\.\d+", engine.__version__)


@pytest.mark.parametrize("command", SUBCOMMANDS)
def test_each_subcommand_shows_examples_and_defaults(command, capsys):
    with pytest.raises(SystemExit) as exit_:
        build_parser().parse_args([command, "--help"])
    assert exit_.value.code == 0
    text = capsys.readouterr().out
    assert "examples:" in text and f"pdimpact {command}" in text.split("examples:")[1]
    if command in ("simulate", "scene"):
        assert "(default: standard)" in text and "m/s" in text and "lattice spacing, m" in text
    if command == "serve":
        assert "(default: $PDIMPACT_PORT or 8000)" in text and "docs/service.md" in text
    if command == "bench":
        assert "(default: 200)" in text


def test_no_help_says_default_none(capsys):
    for command in SUBCOMMANDS:
        with pytest.raises(SystemExit):
            build_parser().parse_args([command, "--help"])
        assert "default: None" not in capsys.readouterr().out


def _example_commands():
    """Every `pdimpact ...` line of the epilogs, continuation lines joined, comments and shell
    redirections dropped, environment assignments in front removed."""
    for name, text in EXAMPLES.items():
        text = text.replace("\\\n", " ")
        for line in text.splitlines():
            words = shlex.split(line.split("#")[0].split(">")[0].split("&&")[0])
            while words and re.fullmatch(r"[A-Z_]+=.*", words[0]):
                words.pop(0)
            if words[:1] == ["pdimpact"] and "SUBCOMMAND" not in words:
                yield name, words[1:]


def test_every_example_parses():
    seen = set()
    for name, argv in _example_commands():
        args = build_parser().parse_args(argv)  # a bad flag exits 2 here and fails the test
        assert args.command == argv[0]
        seen.add(args.command)
        if name != "pdimpact":
            assert args.command == name, f"the {name} help shows a {args.command} example"
    assert seen == set(SUBCOMMANDS)


def test_a_bad_flag_is_one_line_and_exit_2():
    done = run_cli("simulate", "--nose", "round")
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1 and done.stderr.startswith("pdimpact: error:")
