"""Both Teensy firmwares compiled and linked against a real Teensy 4 core, when TEENSY_CORE_DIR points at one
(skipped otherwise: CI has no core, and tests/test_firmware_cross.py checks the same calls against the
stand-in declarations in firmware/test/teensy_api).

TEENSY_CORE_DIR: a PaulStoffregen/cores checkout (holding teensy4/) or a framework-arduinoteensy package
(holding cores/teensy4/ and libraries/). The Wire and EEPROM libraries come from TEENSY_LIBRARIES_DIR,
else from the package's libraries/, else from beside the cores checkout (PaulStoffregen/Wire, .../EEPROM).
Built as PlatformIO's teensy 5.2.0 platform builds a Teensy 4.0 sketch, with Debian's arm-none-eabi-gcc; the
project's sources with -Wall -Wextra -Werror (the core's headers as system headers), the core without
warnings. Prints the core's release and each image's size:

    TEENSY_CORE_DIR=/tmp/teensy/cores .venv/bin/python -m pytest tests/test_firmware_core.py -s
"""

from __future__ import annotations

import os
import shutil
import subprocess
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from panovine.firmware.native import FIRMWARE_DIR

ARCH = ["-mcpu=cortex-m7", "-mthumb", "-mfloat-abi=hard", "-mfpu=fpv5-d16"]
DEFINES = ["-D__IMXRT1062__", "-DARDUINO_TEENSY40", "-DF_CPU=600000000", "-DUSB_SERIAL", "-DLAYOUT_US_ENGLISH",
           "-DARDUINO=10805", "-DTEENSYDUINO=162", "-DCORE_TEENSY"]
COMMON = [*ARCH, "-O2", "-ffunction-sections", "-fdata-sections", "-nostdlib", *DEFINES]
CXX_ONLY = ["-std=gnu++17", "-fno-exceptions", "-felide-constructors", "-fno-rtti", "-fno-threadsafe-statics",
            "-Wno-error=narrowing", "-fpermissive"]
OURS = ["-Wall", "-Wextra", "-Werror"]
LIB = FIRMWARE_DIR / "lib"
PROJECT_INCLUDES = [LIB / "panovine_protocol", LIB / "panovine_node" / "src", LIB / "panovine_teensy4" / "src",
                    LIB / "panovine_teensy" / "src"]
SHARED_SOURCES = (sorted((LIB / "panovine_node" / "src").glob("*.cpp")) + sorted((LIB / "panovine_teensy4" / "src").glob("*.cpp"))
                  + sorted((LIB / "panovine_teensy" / "src").glob("*.cpp")))
IMAGES = {"lead_mcu": FIRMWARE_DIR / "lead_mcu", "teensy_local": FIRMWARE_DIR / "teensy_local"}


def _core() -> tuple[Path, Path, Path]:
    """(teensy4 core dir, Wire dir, EEPROM dir), or a skip."""
    root = os.environ.get("TEENSY_CORE_DIR")
    if not root:
        pytest.skip("TEENSY_CORE_DIR is not set (a PaulStoffregen/cores checkout or a framework-arduinoteensy package)")
    root_path = Path(root)
    teensy4 = next((d for d in (root_path / "teensy4", root_path / "cores" / "teensy4") if (d / "imxrt1062.ld").is_file()), None)
    if teensy4 is None:
        pytest.fail(f"TEENSY_CORE_DIR={root} holds neither teensy4/ nor cores/teensy4/ with imxrt1062.ld")
    libraries = os.environ.get("TEENSY_LIBRARIES_DIR")
    candidates = [Path(libraries)] if libraries else [root_path / "libraries", root_path.parent]
    for lib_root in candidates:
        if (lib_root / "Wire" / "Wire.h").is_file() and (lib_root / "EEPROM" / "EEPROM.h").is_file():
            return teensy4, lib_root / "Wire", lib_root / "EEPROM"
    pytest.fail(f"no Wire/ and EEPROM/ libraries in {' or '.join(map(str, candidates))}: set TEENSY_LIBRARIES_DIR")


def _release(teensy4: Path) -> str:
    git = subprocess.run(["git", "-C", str(teensy4), "describe", "--tags", "--always"], capture_output=True, text=True)
    return git.stdout.strip() if git.returncode == 0 else "(not a git checkout)"


def _compile(src: Path, obj: Path, includes: list[Path], system: list[Path], ours: bool) -> str:
    gcc = "arm-none-eabi-gcc" if src.suffix in (".c", ".S") else "arm-none-eabi-g++"
    flags = [*COMMON, *(CXX_ONLY if gcc.endswith("g++") else []), *(OURS if ours else ["-w"])]
    if src.suffix == ".S":
        flags += ["-x", "assembler-with-cpp"]
    cmd = [gcc, *flags, *(f"-I{d}" for d in includes), *(a for d in system for a in ("-isystem", str(d))),
           "-c", str(src), "-o", str(obj)]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    return "" if proc.returncode == 0 and not (ours and proc.stderr) else f"{src}:\n{proc.stderr}"


@pytest.fixture(scope="module")
def images(tmp_path_factory, request) -> dict[str, Path]:
    teensy4, wire, eeprom = _core()
    for tool in ("arm-none-eabi-gcc", "arm-none-eabi-g++", "arm-none-eabi-size"):
        if shutil.which(tool) is None:
            pytest.fail(f"{tool} not found: install gcc-arm-none-eabi and libstdc++-arm-none-eabi-newlib (make setup)")
    out = tmp_path_factory.mktemp("teensy-core")
    core_sources = sorted(p for p in teensy4.iterdir() if p.suffix in (".c", ".cpp", ".S"))
    wire_sources = sorted(wire.glob("*.cpp"))
    system = [teensy4, wire, eeprom]
    jobs = []  # (source, object, include dirs, ours)
    for src in core_sources:
        jobs.append((src, out / "core" / f"{src.name}.o", [], False))
    for src in wire_sources:
        jobs.append((src, out / "wire" / f"{src.name}.o", [wire / "utility"], False))
    for src in SHARED_SOURCES:
        jobs.append((src, out / "shared" / f"{src.parent.parent.name}_{src.stem}.o", PROJECT_INCLUDES, True))
    for name, folder in IMAGES.items():
        jobs.append((folder / "main.cpp", out / name / "main.o", [*PROJECT_INCLUDES, folder], True))
    for _, obj, _, _ in jobs:
        obj.parent.mkdir(parents=True, exist_ok=True)
    with ThreadPoolExecutor(max_workers=2) as pool:
        problems = [p for p in pool.map(lambda j: _compile(j[0], j[1], j[2], system, j[3]), jobs) if p]
    assert not problems, "\n".join(problems)

    core_objects = [str(o) for _, o, _, ours in jobs if not ours]
    shared_objects = [str(o) for src, o, _, ours in jobs if ours and src in SHARED_SOURCES]
    elves = {}
    for name in IMAGES:
        elf = out / f"{name}.elf"
        link = ["arm-none-eabi-gcc", *ARCH, "-O2", "-Wl,--gc-sections,--relax,--no-warn-rwx-segments",
                f"-T{teensy4 / 'imxrt1062.ld'}", "-Wl,--defsym=__rtc_localtime=0", str(out / name / "main.o"),
                *shared_objects, *core_objects, "-lm", "-lstdc++", "-o", str(elf)]
        proc = subprocess.run(link, capture_output=True, text=True)
        assert proc.returncode == 0, f"linking {name} against {teensy4}:\n{proc.stderr}"
        elves[name] = elf
    sizes = subprocess.run(["arm-none-eabi-size", *map(str, elves.values())], capture_output=True, text=True, check=True)
    with request.config.pluginmanager.get_plugin("capturemanager").global_and_fixture_disabled():
        print(f"\nTeensy core {teensy4} ({_release(teensy4)}), Wire {wire}, EEPROM {eeprom}:\n{sizes.stdout.rstrip()}")
    return elves


def test_both_firmwares_link_against_the_core(images):
    for name, elf in images.items():
        assert elf.stat().st_size > 0, name


def test_the_local_holds_de_low_from_the_cores_startup_hook(images):
    """Our startup_middle_hook must replace the core's weak default, or DE floats until setup()."""
    nm = subprocess.run(["arm-none-eabi-nm", str(images["teensy_local"])], capture_output=True, text=True, check=True).stdout
    hooks = [line.split() for line in nm.splitlines() if line.endswith(" startup_middle_hook")]
    assert hooks and hooks[0][1] == "T", hooks  # strong (T), not the core's weak alias (W)


@pytest.mark.parametrize("what", ["HardwareSerial had addMemoryForRead", "HardwareSerial had transmitterEnable",
                                  "teensy:: beside `using namespace`"])
def test_the_stand_in_declarations_reject_what_this_core_rejects(tmp_path, what):
    """The reverse of tests/test_firmware_cross.py's check: the real core refuses the same old code."""
    from test_firmware_cross import CODE_FOR_OLDER_CORES

    teensy4, wire, eeprom = _core()
    src = tmp_path / "old_api.cpp"
    src.write_text(f"#include <Arduino.h>\n{CODE_FOR_OLDER_CORES[what]}\n")
    proc = subprocess.run(["arm-none-eabi-g++", *COMMON, *CXX_ONLY, "-isystem", str(teensy4), "-fsyntax-only", str(src)],
                          capture_output=True, text=True)
    assert proc.returncode != 0 and "error" in proc.stderr, proc.stderr
