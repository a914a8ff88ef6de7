"""The firmware's C++ unit tests (firmware/test/test_*/), built with CMake and run here; no PlatformIO."""

from __future__ import annotations

import subprocess

import pytest

from panovine.firmware.native import FIRMWARE_DIR, build_native

UNIT_TESTS = sorted(p.name for p in (FIRMWARE_DIR / "test").glob("test_*") if p.is_dir())


@pytest.fixture(scope="module")
def build_dir():
    return build_native(targets=tuple(UNIT_TESTS))


def test_every_test_folder_is_found():
    assert {"test_encoder", "test_motor", "test_bno055", "test_config_store", "test_local_node", "test_lead_node"} <= set(UNIT_TESTS)


@pytest.mark.parametrize("name", UNIT_TESTS)
def test_unit_program(build_dir, name):
    proc = subprocess.run([str(build_dir / name)], capture_output=True, text=True, timeout=120)
    lines = proc.stdout.splitlines()
    failures = [line for line in lines if line.startswith("FAIL ")]
    passes = [line for line in lines if line.startswith("PASS ")]
    assert not failures, "\n".join(failures)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert len(passes) >= 5, f"{name} ran only {len(passes)} tests"
