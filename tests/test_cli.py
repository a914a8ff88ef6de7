"""The `panovine` dispatcher: help, version, and behaving like a Unix tool in a pipeline."""

from __future__ import annotations

import argparse
import subprocess
import sys

import pytest

from panovine import __version__
from panovine.app.arguments import image_size_arg, positive_int_arg
from panovine.app.cli import COMMANDS, main

PANOVINE = [sys.executable, "-m", "panovine"]


def test_no_command_lists_every_subcommand_with_its_help(capsys):
    assert main([]) == 2
    out = capsys.readouterr().out
    for name, (_, help_) in COMMANDS.items():
        assert f"  {name:<14}{help_}" in out  # one line per command, as the table says


@pytest.mark.parametrize("name", list(COMMANDS))
def test_every_command_answers_help_with_its_own_options(capsys, name):
    with pytest.raises(SystemExit) as exit_:
        main([name, "--help"])
    assert exit_.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith(f"usage: panovine {name}")
    assert "-h, --help" in out and len(out.splitlines()) > 3


def test_an_unknown_command_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["flash"])
    assert exit_.value.code == 2
    assert "invalid choice: 'flash'" in capsys.readouterr().err


def test_light_commands_do_not_load_torch_or_the_simulator():
    probe = ("import sys; from panovine.app.cli import main; code = main(['protocol', 'check']); "
             "print(code, sorted(m for m in ('torch', 'panovine.sim.robot', 'panovine.policy.model') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120).stdout
    assert out.strip().splitlines()[-1] == "0 []"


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


@pytest.mark.parametrize("text, size", [("96x96", (96, 96)), ("240X320", (240, 320)), ("8x9", (8, 9))])
def test_frame_sizes_are_read_height_first(text, size):
    assert image_size_arg(text) == size


@pytest.mark.parametrize("text, message", [("96", "HEIGHTxWIDTH"), ("ax3", "HEIGHTxWIDTH"), ("4x96", "at least 8x8")])
def test_bad_frame_sizes_are_refused_by_name(text, message):
    with pytest.raises(argparse.ArgumentTypeError, match=message):
        image_size_arg(text)


@pytest.mark.parametrize("text, message", [("0", "at least 1"), ("-3", "at least 1"), ("two", "whole number")])
def test_counts_must_be_positive_whole_numbers(text, message):
    with pytest.raises(argparse.ArgumentTypeError, match=message):
        positive_int_arg(text)


def test_a_bad_size_on_the_command_line_is_one_usage_line(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["sim", "collect", "--out", "unused.zarr", "--size", "4x4"])
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert "argument --size: frames must be at least 8x8 pixels, got '4x4'" in err
    assert "Traceback" not in err
