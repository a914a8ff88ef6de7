"""PlatformIO runner for `pio test -e native`: the unit-test programs print "PASS name" / "FAIL name: why"
lines (firmware/test/unit_check.h); this turns them into PlatformIO test cases. The same programs run
without PlatformIO through CMake (tests/test_firmware_unit.py)."""

from platformio.public import TestCase, TestRunnerBase, TestStatus


class CustomTestRunner(TestRunnerBase):
    def on_testing_line_output(self, line):
        print(line, end="")
        word, _, rest = line.strip().partition(" ")
        if word == "PASS":
            self.test_suite.add_case(TestCase(name=rest, status=TestStatus.PASSED))
        elif word == "FAIL":
            name, _, message = rest.partition(": ")
            self.test_suite.add_case(TestCase(name=name, status=TestStatus.FAILED, message=message))
