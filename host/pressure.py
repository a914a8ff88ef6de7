"""Body pressure: units, and the chain kPa <-> regulator volts <-> lead MCU counts.

Setpoint: kPa -> command volts (regulator's input scale) -> lead PWM counts (the lead's filtered and
amplified PWM reaches `full_scale_volts` at `full_scale_counts`). Feedback: lead ADC counts -> monitor
volts -> kPa. The packet spec carries millivolts both ways (PRESSURE_SETPOINT.setpoint_mv,
BUS_SNAPSHOT.pressure_feedback_mv): the bus client sends `setpoint(kpa).millivolts` and reads
`monitor_kpa(feedback_mv / 1000)`; the counts are for the lead's side of the same scale.
"""

from __future__ import annotations

from dataclasses import dataclass

from panovine.host.config import CountScale, PressureConfig

KPA_PER_PSI = 6.894757293168361  # 1 lbf/in^2 in kPa (exact by definition of the pound and inch)


def psi_to_kpa(psi: float) -> float:
    return psi * KPA_PER_PSI


def kpa_to_psi(kpa: float) -> float:
    return kpa / KPA_PER_PSI


@dataclass(frozen=True)
class PressureSetpoint:
    requested_kpa: float
    kpa: float  # what the counts command, after the safety clamp and the PWM's resolution
    volts: float  # at the regulator's command input
    counts: int  # lead PWM value
    clamped: bool  # the request was outside [lowest commandable, max_kpa]

    @property
    def millivolts(self) -> int:
        return round(self.volts * 1000)

    def message(self) -> str:
        return f"pressure {self.requested_kpa:.1f} kPa limited to {self.kpa:.1f} kPa"


def _volts_to_counts(volts: float, scale: CountScale) -> int:
    return int(min(max(round(volts / scale.full_scale_volts * scale.full_scale_counts), 0), scale.full_scale_counts))


def _counts_to_volts(counts: float, scale: CountScale) -> float:
    return counts / scale.full_scale_counts * scale.full_scale_volts


class PressureScale:
    def __init__(self, config: PressureConfig):
        self.config = config

    @property
    def min_kpa(self) -> float:
        return self.config.command_volts_to_kpa.y[0]

    def setpoint(self, kpa: float) -> PressureSetpoint:
        """kPa -> lead PWM counts, clamped to [lowest commandable, max_kpa]."""
        if kpa != kpa:
            raise ValueError("pressure setpoint must be a number, got NaN")
        target = min(max(kpa, self.min_kpa), self.config.max_kpa)
        counts = _volts_to_counts(self.config.command_volts_to_kpa.inverse(target), self.config.setpoint_pwm)
        volts = _counts_to_volts(counts, self.config.setpoint_pwm)
        return PressureSetpoint(requested_kpa=kpa, kpa=self.config.command_volts_to_kpa(volts), volts=volts,
                                counts=counts, clamped=target != kpa)

    def step(self, current_kpa: float, presses: int) -> PressureSetpoint:
        """Joystick X/A: move the setpoint by `presses` steps (negative lowers it)."""
        return self.setpoint(current_kpa + presses * self.config.step_kpa)

    def default(self) -> PressureSetpoint:
        return self.setpoint(self.config.default_kpa)

    def feedback_kpa(self, adc_counts: float) -> float:
        """Lead ADC counts of the regulator's monitor output -> kPa."""
        return self.monitor_kpa(_counts_to_volts(adc_counts, self.config.feedback_adc))

    def monitor_kpa(self, volts: float) -> float:
        """Regulator monitor output, V -> kPa."""
        return self.config.monitor_volts_to_kpa(volts)

    def feedback_counts(self, kpa: float) -> int:
        """The ADC reading a monitor output at kpa gives (the simulated lead produces it)."""
        return _volts_to_counts(self.config.monitor_volts_to_kpa.inverse(kpa), self.config.feedback_adc)
