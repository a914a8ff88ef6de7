"""Calibration tables from recorded sweeps, and writing them back into a robot config.

A joint sweep pairs encoder ticks with an externally measured angle (protractor, motion capture); a
length sweep pairs the spool odometer with the measured deployed length. Samples are sorted, binned
(samples whose x falls in one bin are averaged, so repeated or dense readings give one breakpoint), and
the result must be strictly monotonic so the table can be inverted. Where it is not, the fit either
fails naming the x range, or (`fix_monotonic=True`) pools the offending neighbours into one breakpoint
(pool-adjacent-violators) and reports which ranges it pooled.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from panovine.calibration import CalibrationError, LookupTable, joint_table_mapping
from panovine.config_file import plain, read_yaml
from panovine.host.config import RobotConfig
from panovine.outputs import staged


@dataclass(frozen=True)
class TableFit:
    table: LookupTable
    samples: int  # finite samples used
    pooled_ranges: tuple[tuple[float, float], ...]  # x ranges merged to restore monotonicity
    max_residual: float  # largest |y - table(x)| over the samples

    def summary(self) -> str:
        pooled = f", pooled {len(self.pooled_ranges)} non-monotonic ranges" if self.pooled_ranges else ""
        return (f"{self.table.name}: {len(self.table.x)} breakpoints from {self.samples} samples, "
                f"max residual {self.max_residual:.3g}{pooled}")


def fit_table(x, y, *, bin_width: float, name: str, fix_monotonic: bool = False,
              increasing: bool | None = None) -> TableFit:
    """Lookup table y(x) from samples. increasing=None takes the direction from the data's trend."""
    x, y = np.asarray(x, float).ravel(), np.asarray(y, float).ravel()
    if x.shape != y.shape:
        raise CalibrationError(f"{name}: got {x.size} x samples but {y.size} y samples")
    if not bin_width > 0:
        raise CalibrationError(f"{name}: bin width must be positive, got {bin_width}")
    finite = np.isfinite(x) & np.isfinite(y)
    x, y = x[finite], y[finite]
    order = np.argsort(x, kind="stable")
    x, y = x[order], y[order]
    bins = np.floor((x - x[0]) / bin_width).astype(np.int64) if x.size else np.zeros(0, np.int64)
    _, first, counts = np.unique(bins, return_index=True, return_counts=True)
    if first.size < 2:
        raise CalibrationError(f"{name}: need samples in at least 2 bins of width {bin_width:g}, got {first.size}")
    bin_x = np.add.reduceat(x, first) / counts
    bin_y = np.add.reduceat(y, first) / counts
    if np.ptp(bin_y) == 0:
        raise CalibrationError(f"{name}: y does not change with x; is the sensor connected?")
    if increasing is None:
        increasing = bool(np.polyfit(bin_x, bin_y, 1)[0] > 0)
    direction = 1.0 if increasing else -1.0
    bad = np.flatnonzero(direction * np.diff(bin_y) <= 0)
    pooled: tuple[tuple[float, float], ...] = ()
    if bad.size and not fix_monotonic:
        i = int(bad[0])
        raise CalibrationError(
            f"{name}: not strictly {'increasing' if increasing else 'decreasing'} between x={bin_x[i]:g} and "
            f"x={bin_x[i + 1]:g} (y {bin_y[i]:g} then {bin_y[i + 1]:g}); re-record the sweep there, use wider "
            f"bins, or let the fit pool such ranges"
        )
    if bad.size:
        bin_x, bin_y, pooled = _pool_adjacent_violators(bin_x, direction * bin_y, counts)
        bin_y = direction * bin_y
        if bin_x.size < 2:
            raise CalibrationError(f"{name}: no monotonic trend left after pooling; the sweep is noise")
    table = LookupTable(tuple(bin_x.tolist()), tuple(bin_y.tolist()), name=name)
    residual = float(np.max(np.abs(y - table(x))))
    return TableFit(table=table, samples=int(x.size), pooled_ranges=pooled, max_residual=residual)


def _pool_adjacent_violators(x, y, weights):
    """Strictly increasing y by merging neighbours that are not; each merged block becomes one
    breakpoint at its weighted mean x and y. Returns x, y and the x ranges that were merged."""
    blocks: list[list[float]] = []  # [weight, sum w*x, sum w*y, x_min, x_max, members]
    for xi, yi, wi in zip(x, y, weights):
        blocks.append([wi, wi * xi, wi * yi, xi, xi, 1])
        while len(blocks) > 1 and blocks[-2][2] / blocks[-2][0] >= blocks[-1][2] / blocks[-1][0]:
            w, sx, sy, lo, hi, n = blocks.pop()
            prev = blocks[-1]
            prev[0] += w; prev[1] += sx; prev[2] += sy; prev[4] = hi; prev[5] += n
    xs = np.array([b[1] / b[0] for b in blocks])
    ys = np.array([b[2] / b[0] for b in blocks])
    pooled = tuple((float(b[3]), float(b[4])) for b in blocks if b[5] > 1)
    return xs, ys, pooled


def joint_table_from_sweep(ticks, angles_deg, *, bin_ticks: float = 500.0, fix_monotonic: bool = False,
                           name: str = "joint sweep") -> TableFit:
    """Primary-encoder ticks vs measured joint angle in degrees -> ticks -> degrees table (the form of
    a config's `encoder_to_degrees`)."""
    return fit_table(ticks, angles_deg, bin_width=bin_ticks, name=name, fix_monotonic=fix_monotonic)


def length_table_from_odometer(odometer_rad, lengths_m, *, bin_rad: float = 2.0, fix_monotonic: bool = False,
                               name: str = "length sweep") -> TableFit:
    """Spool odometer vs measured deployed length -> odometer -> length table (must increase)."""
    return fit_table(odometer_rad, lengths_m, bin_width=bin_rad, name=name, fix_monotonic=fix_monotonic,
                     increasing=True)


def read_sweep_csv(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Two numeric columns (x, y), an optional header row, '#' comments."""
    xs, ys, header_seen = [], [], False
    with open(path, newline="") as f:
        for line_no, row in enumerate(csv.reader(f), start=1):
            if not row or row[0].lstrip().startswith("#"):
                continue
            try:
                if len(row) != 2:
                    raise ValueError(f"expected 2 columns, got {len(row)}")
                x, y = float(row[0]), float(row[1])
            except ValueError as err:
                if not xs and not header_seen:
                    header_seen = True  # column names before the first sample
                    continue
                raise CalibrationError(f"{path}:{line_no}: {err}") from None
            xs.append(x)
            ys.append(y)
    return np.array(xs), np.array(ys)


class _TableDumper(yaml.SafeDumper):
    """Plain YAML: no anchors; number lists and small flat mappings on one line, as a person writes them."""

    def ignore_aliases(self, data) -> bool:
        return True


def _is_scalar(value) -> bool:
    return value is None or isinstance(value, (bool, int, float, str))


_TableDumper.add_representer(
    list,
    lambda dumper, items: dumper.represent_sequence(
        "tag:yaml.org,2002:seq", items, flow_style=all(isinstance(i, (int, float)) for i in items)
    ),
)
_TableDumper.add_representer(
    dict,
    lambda dumper, mapping: dumper.represent_mapping(
        "tag:yaml.org,2002:map", mapping, flow_style=len(mapping) <= 4 and all(map(_is_scalar, mapping.values()))
    ),
)


def write_tables(config_path: str | Path, *, joint_tables: dict[int, LookupTable] | None = None,
                 length_table: LookupTable | None = None, out_path: str | Path | None = None) -> RobotConfig:
    """Put calibration tables into a robot config file (joint tables in ticks -> degrees, the length
    table odometer rad -> m). The result is validated before anything is written; the file is
    rewritten as plain YAML (anchors expanded; only its leading comment block kept), so keep the
    hand-written original under version control."""
    config_path = Path(config_path)
    out_path = Path(out_path or config_path)
    RobotConfig.load(config_path)  # a broken file gets its own error, not one about the new tables
    text = config_path.read_text(encoding="utf-8")
    data = plain(read_yaml(config_path).data)  # as the config reader reads it (1e-1 is a number)
    data.pop("templates", None)  # merged into the joints already; a stale template would mislead
    for index, table in (joint_tables or {}).items():
        if not 0 <= index < len(data.get("joints", [])):
            raise CalibrationError(f"no joint {index} in {config_path}")
        joint_table = joint_table_mapping(table.scaled(np.pi / 180))  # the one joint-table schema
        data["joints"][index] = {**data["joints"][index], "encoder_to_degrees": joint_table}
    if length_table is not None:
        data["spool"] = {**data["spool"], "odometer_to_length_m": length_table.to_mapping()}
    config = RobotConfig.from_mapping(data, base_dir=config_path.resolve().parent, source=out_path)
    header = ""
    for line in text.splitlines():
        if not line.startswith("#"):
            break
        header += line + "\n"
    body = yaml.dump(data, Dumper=_TableDumper, sort_keys=False, width=120)
    with staged(out_path) as partial:
        partial.write_text(header + "# Calibration tables written by panovine.host.calibration.\n" + body)
    return config
