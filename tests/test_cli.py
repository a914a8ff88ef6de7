"""The `panovine` dispatcher: help, version, and behaving like a Unix tool in a pipeline."""

from __future__ import annotations

import subprocess
import sys

from panovine import __version__
from panovine.cli import COMMANDS, main

PANOVINE = [sys.executable, "-m", "panovine"]


def test_no_command_lists_every_subcommand(capsys):
    assert main([]) == 2
    out = capsys.readouterr().out
    assert all(name in out for name in COMMANDS)


def test_version(capsys):
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == __version__


def test_a_closed_pipe_ends_the_command_quietly():
    # The reader is gone before the command writes a byte, as with `panovine protocol docs | head -0`.
    proc = subprocess.Popen([*PANOVINE, "protocol", "docs"], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()
    stderr = proc.stderr.read().decode()
    assert proc.wait(timeout=60) == 141
    assert stderr == ""
