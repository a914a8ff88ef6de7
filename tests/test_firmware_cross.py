"""Cross-compile of the firmware for the Teensy 4.0 (Cortex-M7) with Debian's arm-none-eabi-g++; any warning fails.

Built: the portable node logic (firmware/lib/panovine_node), the i.MX RT1062 register code
(firmware/lib/panovine_teensy4), and the Arduino-side HAL and both mains against declarations of the Teensy
core API (firmware/test/teensy_api: the signatures of PaulStoffregen/cores teensy4 and Wire), which checks
every core call without Teensyduino. Prints the object sizes (run pytest with -s to see them)."""

from __future__ import annotations

import shutil
import subprocess
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from panovine.firmware.native import FIRMWARE_DIR

CXX = "arm-none-eabi-g++"
FLAGS = [
    "-std=gnu++17", "-mcpu=cortex-m7", "-mfloat-abi=hard", "-mfpu=fpv5-d16", "-mthumb", "-Os",
    "-fno-exceptions", "-fno-rtti", "-ffunction-sections", "-fdata-sections",
    "-Wall", "-Wextra", "-Wshadow", "-Wdouble-promotion", "-Wcast-align", "-Wnon-virtual-dtor", "-Werror",
    "-D__IMXRT1062__", "-DARDUINO_TEENSY40",  # as PlatformIO's teensy40 board defines them
]
LIB = FIRMWARE_DIR / "lib"
INCLUDES = [LIB / "panovine_protocol", LIB / "panovine_node" / "src", LIB / "panovine_teensy4" / "src",
            LIB / "panovine_teensy" / "src", FIRMWARE_DIR / "teensy_local", FIRMWARE_DIR / "lead_mcu"]
# The core's headers are not project code: like PlatformIO's framework package, they are system headers.
CORE_API = FIRMWARE_DIR / "test" / "teensy_api"
NODE_SOURCES = sorted((LIB / "panovine_node" / "src").glob("*.cpp"))
HAL_SOURCES = sorted((LIB / "panovine_teensy4" / "src").glob("*.cpp")) + sorted((LIB / "panovine_teensy" / "src").glob("*.cpp"))
MAINS = [FIRMWARE_DIR / "teensy_local" / "main.cpp", FIRMWARE_DIR / "lead_mcu" / "main.cpp"]
HEAP_SYMBOLS = {"malloc", "free", "calloc", "realloc", "_Znwj", "_Znaj", "_ZdlPv", "_ZdaPv"}


@pytest.fixture(scope="module")
def objects(tmp_path_factory, request) -> dict[Path, Path]:
    if shutil.which(CXX) is None:
        pytest.fail(f"{CXX} not found: install gcc-arm-none-eabi and libstdc++-arm-none-eabi-newlib (make setup)")
    out_dir = tmp_path_factory.mktemp("arm")

    def compile_one(src: Path) -> tuple[Path, Path, subprocess.CompletedProcess]:
        obj = out_dir / f"{src.parent.name}_{src.stem}.o"
        cmd = [CXX, *FLAGS, *(f"-I{d}" for d in INCLUDES), "-isystem", str(CORE_API), "-c", str(src), "-o", str(obj)]
        return src, obj, subprocess.run(cmd, capture_output=True, text=True)

    with ThreadPoolExecutor(max_workers=2) as pool:
        results = list(pool.map(compile_one, NODE_SOURCES + HAL_SOURCES + MAINS))
    problems = [f"{src.relative_to(FIRMWARE_DIR)}:\n{proc.stderr}" for src, _, proc in results if proc.returncode or proc.stderr]
    assert not problems, "\n".join(problems)
    objs = {src: obj for src, obj, _ in results}
    sizes = subprocess.run(["arm-none-eabi-size", *(obj.name for obj in objs.values())], cwd=out_dir, capture_output=True, text=True, check=True)
    # Straight to the terminal (test output is captured), so every CI log shows the sizes.
    with request.config.pluginmanager.get_plugin("capturemanager").global_and_fixture_disabled():
        print("\narm-none-eabi-size (Cortex-M7, -Os):\n" + sizes.stdout.rstrip())
    return objs


def _size_columns(obj: Path) -> tuple[int, int, int]:
    line = subprocess.run(["arm-none-eabi-size", str(obj)], capture_output=True, text=True, check=True).stdout.splitlines()[1]
    text, data, bss = (int(v) for v in line.split()[:3])
    return text, data, bss


def test_everything_compiles_without_a_warning(objects):
    assert all(obj.stat().st_size > 0 for obj in objects.values())
    assert set(objects) == set(NODE_SOURCES + HAL_SOURCES + MAINS)


def test_node_logic_has_no_globals_and_no_heap(objects):
    # Many nodes live in one simulator process: the logic keeps all state in its objects.
    for src in NODE_SOURCES:
        obj = objects[src]
        text, data, bss = _size_columns(obj)
        assert text > 0 and data == 0 and bss == 0, f"{src.name}: data={data} bss={bss}"
        undefined = subprocess.run(["arm-none-eabi-nm", "-u", str(obj)], capture_output=True, text=True, check=True).stdout
        used = {line.split()[-1] for line in undefined.splitlines() if line.strip()}
        assert not used & HEAP_SYMBOLS, f"{src.name} uses the heap: {used & HEAP_SYMBOLS}"


def test_mains_allocate_nothing_on_the_heap(objects):
    for src in MAINS + HAL_SOURCES:
        undefined = subprocess.run(["arm-none-eabi-nm", "-u", str(objects[src])], capture_output=True, text=True, check=True).stdout
        used = {line.split()[-1] for line in undefined.splitlines() if line.strip()}
        assert not used & HEAP_SYMBOLS, f"{src.name} uses the heap: {used & HEAP_SYMBOLS}"


# What broke on Teensyduino 1.59 and later: code written for the older core must fail against the stand-ins
# too, or CI would not see the next such break either.
CODE_FOR_OLDER_CORES = {
    "HardwareSerial had addMemoryForRead": "void f(HardwareSerial& s, uint8_t* b) { s.addMemoryForRead(b, 8); }",
    "HardwareSerial had addMemoryForWrite": "void f(HardwareSerial& s, uint8_t* b) { s.addMemoryForWrite(b, 8); }",
    "HardwareSerial had transmitterEnable": "void f(HardwareSerial& s) { s.transmitterEnable(2); }",
    "teensy:: beside `using namespace`": "namespace panovine { namespace teensy { struct X {}; } }\n"
                                           "using namespace panovine;\nteensy::X x;",
}


@pytest.mark.parametrize("code", CODE_FOR_OLDER_CORES.values(), ids=CODE_FOR_OLDER_CORES.keys())
def test_the_stand_in_core_rejects_what_the_current_core_rejects(tmp_path, code):
    if shutil.which(CXX) is None:
        pytest.fail(f"{CXX} not found: install gcc-arm-none-eabi (make setup)")
    src = tmp_path / "old_api.cpp"
    src.write_text(f"#include <Arduino.h>\n{code}\n")
    proc = subprocess.run([CXX, *FLAGS, "-isystem", str(CORE_API), "-fsyntax-only", str(src)], capture_output=True, text=True)
    assert proc.returncode != 0 and "error" in proc.stderr, proc.stderr
