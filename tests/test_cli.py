"""The dispatcher: command listing and the one-sentence error contract."""

from __future__ import annotations

import subprocess
import sys

from r2c.cli import COMMANDS, main


def test_help_lists_every_command(capsys) -> None:
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    for name in COMMANDS:
        assert name in out


def test_unknown_command_is_one_sentence_and_exit_2(capsys) -> None:
    assert main(["frobnicate"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("r2c: error: unknown command 'frobnicate'")
    assert "\n" not in err


def test_console_script_help_for_every_command() -> None:
    for name in COMMANDS:
        proc = subprocess.run([sys.executable, "-m", "r2c.cli", name, "--help"], capture_output=True, text=True)
        assert proc.returncode == 0, f"{name} --help failed: {proc.stderr[-500:]}"
        assert "usage" in proc.stdout.lower()


def test_version_comes_from_the_package_metadata(capsys) -> None:
    from importlib.metadata import version

    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"r2c {version('r2c')}"
    proc = subprocess.run([sys.executable, "-m", "r2c.cli", "--version"], capture_output=True, text=True)
    assert proc.returncode == 0 and proc.stdout.strip() == f"r2c {version('r2c')}"
