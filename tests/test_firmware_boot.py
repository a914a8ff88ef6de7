"""The local unit's real Teensy main and HAL (firmware/teensy_local/main.cpp, firmware/lib/panovine_teensy) run
on the host against a recording fake of the Teensy core (firmware/test/teensy_boot): the RS-485 DE pin is
driven low from the core's startup hook, before anything else and long before setup(), and never high until
the UART owns it; a config write is byte by byte under the lengthened watchdog, even at a sector erase per
byte. The host compiler builds it; no Teensyduino needed."""

from __future__ import annotations

import shutil
import subprocess

import pytest

from panovine.firmware.native import FIRMWARE_DIR

LIB = FIRMWARE_DIR / "lib"
INCLUDES = [FIRMWARE_DIR / "test" / "teensy_boot", FIRMWARE_DIR / "test", LIB / "panovine_protocol",
            LIB / "panovine_node" / "src", LIB / "panovine_teensy4" / "src", LIB / "panovine_teensy" / "src",
            FIRMWARE_DIR / "teensy_local"]
SOURCES = [*sorted((FIRMWARE_DIR / "test" / "teensy_boot").glob("*.cpp")), FIRMWARE_DIR / "teensy_local" / "main.cpp",
           LIB / "panovine_teensy" / "src" / "arduino_hal.cpp", *sorted((LIB / "panovine_node" / "src").glob("*.cpp"))]


@pytest.fixture(scope="module")
def boot_test(tmp_path_factory):
    cxx = shutil.which("g++") or shutil.which("clang++")
    if cxx is None:
        pytest.fail("no host C++ compiler: install build-essential (make setup)")
    exe = tmp_path_factory.mktemp("boot") / "boot_test"
    cmd = [cxx, "-std=c++17", "-O1", "-Wall", "-Wextra", "-Wshadow", "-Werror", "-DARDUINO_TEENSY40",
           "-DPANOVINE_NODE_ADDRESS=3", "-isystem", str(FIRMWARE_DIR / "test" / "teensy_api"),
           *(f"-I{d}" for d in INCLUDES), *map(str, SOURCES), "-o", str(exe)]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    return exe


def test_the_local_main_on_the_fake_core(boot_test):
    proc = subprocess.run([str(boot_test)], capture_output=True, text=True, timeout=60)
    failures = [line for line in proc.stdout.splitlines() if line.startswith("FAIL ")]
    assert not failures, "\n".join(failures)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert proc.stdout.count("PASS ") == 3, proc.stdout
