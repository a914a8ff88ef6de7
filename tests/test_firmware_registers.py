"""Every register constant of firmware/lib/panovine_teensy4 against the i.MX RT1060 Processor Reference
Manual (IMXRT1060RM rev. 3), and, when TEENSY_CORE_DIR points at a Teensy core checkout, against the core's
own imxrt.h as well.

The table below is the manual's, written down independently of the firmware: register base + offset, and
each field's bit position and width. A constant the table does not know fails the test, so a new one cannot
slip in unchecked. (The firmware's value for the WDOG3 clock gate was once SAI2's, CCGR5 CG10.)"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest

from panovine.firmware.native import FIRMWARE_DIR

SOURCES = [FIRMWARE_DIR / "lib" / "panovine_teensy4" / "src" / name
           for name in ("teensy4_registers.h", "teensy4_registers.cpp")]

SRC, CCM, RTWDOG = 0x400F_8000, 0x400F_C000, 0x400B_C000  # peripheral base addresses (memory map chapter)


def field(lsb: int, width: int = 1, value: int | None = None) -> int:
    """A register field at bits [lsb + width - 1 : lsb] set to `value` (default: all ones)."""
    return ((1 << width) - 1 if value is None else value) << lsb


# name -> (what the manual says, the value it implies)
MANUAL = {
    # addresses
    "kSrcSrsr": ("SRC_SRSR, SRC base + 0x08", SRC + 0x08),
    "kSrcGpr5": ("SRC_GPR5, SRC base + 0x30 (GPR1 at 0x20, 4 bytes each)", SRC + 0x30),
    "kCcmCcgr5": ("CCM_CCGR5, CCM base + 0x7C (CCGR0 at 0x68, 4 bytes each)", CCM + 0x7C),
    "kWdog3Cs": ("RTWDOG (WDOG3) CS, base + 0x0", RTWDOG + 0x0),
    "kWdog3Cnt": ("RTWDOG CNT, base + 0x4", RTWDOG + 0x4),
    "kWdog3Toval": ("RTWDOG TOVAL, base + 0x8", RTWDOG + 0x8),
    "kWdog3Win": ("RTWDOG WIN, base + 0xC", RTWDOG + 0xC),
    # CCM_CCGR5: CG0 rom, CG1 flexio1, CG2 wdog3, ..., CG10 sai2 (two bits each)
    "kCcgr5Wdog3": ("CCGR5 CG2 (bits 5:4) = 0b11, wdog3 clock on in run and wait", field(4, 2, 0b11)),
    # RTWDOG_CS
    "kCsUpdate": ("CS UPDATE, bit 5", field(5)),
    "kCsEn": ("CS EN, bit 7", field(7)),
    "kCsClkLpo": ("CS CLK (bits 9:8) = 0b01, LPO clock", field(8, 2, 0b01)),
    "kCsRcs": ("CS RCS, bit 10", field(10)),
    "kCsUlk": ("CS ULK, bit 11", field(11)),
    "kCsCmd32En": ("CS CMD32EN, bit 13", field(13)),
    "kCsFlg": ("CS FLG, bit 14", field(14)),
    "kUnlockKey": ("RTWDOG unlock key, one 32-bit write to CNT", 0xD928_C520),
    "kRefreshKey": ("RTWDOG refresh key, one 32-bit write to CNT", 0xB480_A602),
    "kLpoHz": ("LPO_CLK, 32 kHz", 32_000),
    "kMaxWatchdogMs": ("TOVAL is 16 bits: 0xFFFF LPO ticks, whole ms", 0xFFFF // 32),
    # SRC_SRSR
    "kSrsrIppResetB": ("SRSR ipp_reset_b, bit 0", field(0)),
    "kSrsrLockupSysresetreq": ("SRSR lockup_sysresetreq, bit 1", field(1)),
    "kSrsrCsuResetB": ("SRSR csu_reset_b, bit 2", field(2)),
    "kSrsrIppUserResetB": ("SRSR ipp_user_reset_b, bit 3", field(3)),
    "kSrsrWdogRstB": ("SRSR wdog_rst_b, bit 4", field(4)),
    "kSrsrJtagRstB": ("SRSR jtag_rst_b, bit 5", field(5)),
    "kSrsrJtagSwRst": ("SRSR jtag_sw_rst, bit 6", field(6)),
    "kSrsrWdog3RstB": ("SRSR wdog3_rst_b, bit 7", field(7)),
    "kSrsrTempsenseRstB": ("SRSR tempsense_rst_b, bit 8", field(8)),
    # Not the manual's: the Teensy core's mark (startup.c) that its fault handler rebooted the MCU.
    "kGpr5FaultReboot": ("Teensy core startup.c: SRC_GPR5 = 0x0BAD00F1 before a fault reboot", 0x0BAD_00F1),
}


def firmware_constants() -> dict[str, int]:
    """name -> value of every `constexpr` in the register files, evaluated like the C++ compiler would."""
    values: dict[str, int] = {}
    for path in SOURCES:
        for name, expr in re.findall(r"constexpr\s+\w+\s+(k\w+)\s*=\s*([^;]+);", path.read_text()):
            python = re.sub(r"\b(0x[0-9A-Fa-f]+|\d+)u\b", r"\1", expr).replace("/", "//")
            values[name] = eval(python, {"__builtins__": {}}, dict(values))  # noqa: S307 (integer expressions)
    return values


def test_every_register_constant_is_the_reference_manuals():
    found = firmware_constants()
    assert set(found) == set(MANUAL), f"constants without a manual entry: {sorted(set(found) - set(MANUAL))}"
    wrong = [f"{name} = 0x{found[name]:X}, the manual: {what} = 0x{value:X}"
             for name, (what, value) in MANUAL.items() if found[name] != value]
    assert not wrong, "\n".join(wrong)


def test_the_wdog3_gate_is_not_sai2s():
    assert firmware_constants()["kCcgr5Wdog3"] != field(20, 2, 0b11)  # CG10: SAI2


# ---- against the core's imxrt.h -------------------------------------------------------------------

def core_teensy4_dir() -> Path:
    root = os.environ.get("TEENSY_CORE_DIR")
    if not root:
        pytest.skip("TEENSY_CORE_DIR is not set (a PaulStoffregen/cores checkout or a framework-arduinoteensy package)")
    for candidate in (Path(root) / "teensy4", Path(root) / "cores" / "teensy4", Path(root)):
        if (candidate / "imxrt.h").is_file():
            return candidate
    pytest.fail(f"TEENSY_CORE_DIR={root} has no teensy4/imxrt.h")


def test_every_register_constant_matches_the_cores_imxrt_h(tmp_path):
    teensy4 = core_teensy4_dir()
    if shutil.which("arm-none-eabi-g++") is None:
        pytest.fail("arm-none-eabi-g++ not found: install gcc-arm-none-eabi (make setup)")
    imxrt = (teensy4 / "imxrt.h").read_text(errors="replace")

    def offset(register: str) -> str:
        match = re.search(rf"#define {register}\s+\(IMXRT_\w+\.offset([0-9A-Fa-f]+)\)", imxrt)
        assert match, f"imxrt.h has no {register}"
        return f"0x{match.group(1)}"

    checks = {
        "kSrcSrsr": f"IMXRT_SRC_ADDRESS + {offset('SRC_SRSR')}",
        "kSrcGpr5": f"IMXRT_SRC_ADDRESS + {offset('SRC_GPR5')}",
        "kCcmCcgr5": f"IMXRT_CCM_ADDRESS + {offset('CCM_CCGR5')}",
        "kWdog3Cs": f"IMXRT_WDOG3_ADDRESS + {offset('WDOG3_CS')}",
        "kWdog3Cnt": f"IMXRT_WDOG3_ADDRESS + {offset('WDOG3_CNT')}",
        "kWdog3Toval": f"IMXRT_WDOG3_ADDRESS + {offset('WDOG3_TOVAL')}",
        "kWdog3Win": f"IMXRT_WDOG3_ADDRESS + {offset('WDOG3_WIN')}",
        "kCcgr5Wdog3": "CCM_CCGR5_WDOG3(CCM_CCGR_ON)",
        "kCsUpdate": "WDOG_CS_UPDATE", "kCsEn": "WDOG_CS_EN", "kCsClkLpo": "WDOG_CS_CLK(1)", "kCsRcs": "WDOG_CS_RCS",
        "kCsUlk": "WDOG_CS_ULK", "kCsCmd32En": "WDOG_CS_CMD32EN", "kCsFlg": "WDOG_CS_FLG",
        "kSrsrIppResetB": "SRC_SRSR_IPP_RESET_B", "kSrsrLockupSysresetreq": "SRC_SRSR_LOCKUP_SYSRESETREQ",
        "kSrsrCsuResetB": "SRC_SRSR_CSU_RESET_B", "kSrsrIppUserResetB": "SRC_SRSR_IPP_USER_RESET_B",
        "kSrsrWdogRstB": "SRC_SRSR_WDOG_RST_B", "kSrsrJtagRstB": "SRC_SRSR_JTAG_RST_B",
        "kSrsrJtagSwRst": "SRC_SRSR_JTAG_SW_RST", "kSrsrWdog3RstB": "SRC_SRSR_WDOG3_RST_B",
        "kSrsrTempsenseRstB": "SRC_SRSR_TEMPSENSE_RST_B",
    }
    source = tmp_path / "registers_vs_imxrt.cpp"
    source.write_text('#include "imxrt.h"\n#include "teensy4_registers.h"\nusing namespace panovine::teensy4;\n' + "".join(
        f'static_assert({name} == static_cast<uint32_t>({expr}), "{name} differs from imxrt.h {expr}");\n'
        for name, expr in checks.items()))
    proc = subprocess.run(
        ["arm-none-eabi-g++", "-std=gnu++17", "-mcpu=cortex-m7", "-mthumb", "-D__IMXRT1062__", "-DARDUINO_TEENSY40",
         "-fsyntax-only", "-isystem", str(teensy4), f"-I{FIRMWARE_DIR / 'lib' / 'panovine_teensy4' / 'src'}",
         f"-I{FIRMWARE_DIR / 'lib' / 'panovine_protocol'}", str(source)],
        capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
