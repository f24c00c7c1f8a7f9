"""Per-target and per-trial metrics as rows, and the CSV files people re-plot from.

``targets.csv`` has exactly the columns of :data:`TARGET_COLUMNS` (b and j at tf in the trials where
two inputs act, dual and mixed, empty where the 2 cm rule leaves the axis out, and elsewhere);
``trials.csv`` one row per trial of each participant; ``curves.csv`` the median and quartile curves
of b(t) and j(t) per axis (dual mode; ``curves_mixed.csv`` the same in mixed mode). The targets missed
(a session's ``target_time_limit_s``) have no row: :class:`TrialCount` counts them, per trial
(``reached.csv``).
"""

from __future__ import annotations

import csv
import math
import warnings
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from apps.analysis.metrics import (
    FloatArray,
    completion_time_s,
    control_distribution,
    mixed_control_distribution,
    normalised_time,
    total_body_displacement,
)
from apps.analysis.recording import CURVE_POINTS
from apps.analysis.sources import ParticipantData

TARGET_COLUMNS = (
    "participant", "trial", "mode", "target_index", "completion_time_s",
    "tbd_x_m", "tbd_y_m", "tbd_z_m", "tbd_alpha_rad", "tbd_beta_rad", "tbd_gamma_rad",
    "b_x", "b_y", "b_z", "j_x", "j_y", "j_z",
)  # fmt: skip
TRIAL_COLUMNS = (
    "participant", "trial", "mode", "targets", "completion_time_median_s", "completion_time_q1_s",
    "completion_time_q3_s", "body_usage_x", "body_usage_y", "body_usage_z",
)  # fmt: skip
REACHED_COLUMNS = ("participant", "trial", "mode", "targets", "reached", "missed")
CURVE_COLUMNS = ("normalised_time", "axis", "b_median", "b_q1", "b_q3", "j_median", "j_q1", "j_q3", "targets")
AXES = ("x", "y", "z")
CURVE_GRID = np.linspace(0.0, 1.0, CURVE_POINTS)


@dataclass(frozen=True, slots=True)
class TargetRow:
    """The metrics of one target; ``b_tf``/``j_tf`` NaN outside dual and mixed trials and on left-out
    axes; ``b_curve``/``j_curve`` (CURVE_POINTS, 3) on the normalised-time grid, None outside them."""

    participant: str
    trial: str
    mode: str
    target_index: int
    completion_time_s: float
    tbd: FloatArray
    b_tf: FloatArray
    j_tf: FloatArray
    b_curve: FloatArray | None
    j_curve: FloatArray | None


def target_rows(participants: Iterable[ParticipantData]) -> list[TargetRow]:
    """Every target of every participant's counted trials, with its metrics."""
    rows = []
    nan3 = np.full(3, np.nan)
    for data in participants:
        for trial in data.trials:
            for target in trial.targets:
                tbd = total_body_displacement(
                    target.body_position_in_world[0],
                    target.body_quat_xyzw[0],
                    target.body_position_in_world[-1],
                    target.body_quat_xyzw[-1],
                )
                b_tf, j_tf, b_curve, j_curve = nan3, nan3, None, None
                shares = None
                if np.all(np.isfinite(target.body_quat_xyzw[0])):
                    if trial.mode == "dual":
                        shares = control_distribution(
                            target.body_quat_xyzw[0], target.link_in_body, target.desired_in_world
                        )
                    elif trial.mode == "mixed" and target.joystick_travel_in_world is not None:
                        shares = mixed_control_distribution(
                            target.body_quat_xyzw[0], target.joystick_travel_in_world, target.desired_in_world
                        )
                if shares is not None:
                    b, j, _ = shares
                    b_tf, j_tf = b[-1], j[-1]
                    s = normalised_time(target.t_s, target.t0_s, target.tf_s)
                    b_curve = np.column_stack([np.interp(CURVE_GRID, s, b[:, k]) for k in range(3)])
                    j_curve = np.column_stack([np.interp(CURVE_GRID, s, j[:, k]) for k in range(3)])
                rows.append(
                    TargetRow(
                        data.participant,
                        trial.trial_name,
                        trial.mode,
                        target.index,
                        completion_time_s(target.t0_s, target.tf_s),
                        tbd,
                        b_tf,
                        j_tf,
                        b_curve,
                        j_curve,
                    )
                )
    return rows


@dataclass(frozen=True, slots=True)
class TrialCount:
    """One participant's trial: its targets validated and missed, and how long each missed one was
    shown [s] (the session's ``target_time_limit_s``)."""

    participant: str
    trial: str
    mode: str
    reached: int
    missed_shown_s: tuple[float, ...]

    @property
    def missed(self) -> int:
        return len(self.missed_shown_s)


def trial_counts(participants: Iterable[ParticipantData]) -> list[TrialCount]:
    """Every counted trial's targets reached and missed."""
    return [
        TrialCount(data.participant, trial.trial_name, trial.mode, len(trial.targets), tuple(trial.missed_s))
        for data in participants
        for trial in data.trials
    ]


def _cell(value: float) -> str:
    return "" if not math.isfinite(value) else repr(float(value))


def _write(path: Path, columns: Sequence[str], rows: Iterable[Sequence[object]]) -> Path:
    with path.open("w", newline="", encoding="utf-8") as stream:
        writer = csv.writer(stream)
        writer.writerow(columns)
        writer.writerows(rows)
    return path


def write_targets(path: Path, rows: Sequence[TargetRow]) -> Path:
    """``targets.csv``: one row per target, the columns of :data:`TARGET_COLUMNS`."""
    return _write(
        path,
        TARGET_COLUMNS,
        (
            [row.participant, row.trial, row.mode, row.target_index, _cell(row.completion_time_s)]
            + [_cell(v) for v in row.tbd]
            + [_cell(v) for v in row.b_tf]
            + [_cell(v) for v in row.j_tf]
            for row in rows
        ),
    )


def write_reached(path: Path, counts: Sequence[TrialCount]) -> Path:
    """``reached.csv``: per participant and trial, its targets, those reached and those missed."""
    return _write(
        path,
        REACHED_COLUMNS,
        ([c.participant, c.trial, c.mode, c.reached + c.missed, c.reached, c.missed] for c in counts),
    )


def _nanmedian(values: FloatArray) -> float:
    finite = values[np.isfinite(values)]
    return float(np.median(finite)) if finite.size else float("nan")


def write_trials(path: Path, rows: Sequence[TargetRow]) -> Path:
    """``trials.csv``: per participant and trial, the completion time's median and quartiles [s]
    and (dual trials) the body usage b(tf) per axis, median over the targets."""
    keys = list(dict.fromkeys((row.participant, row.trial, row.mode) for row in rows))
    out = []
    for participant, trial, mode in keys:
        mine = [row for row in rows if (row.participant, row.trial) == (participant, trial)]
        times = np.array([row.completion_time_s for row in mine])
        usage = np.array([row.b_tf for row in mine])
        q1, median, q3 = np.percentile(times, [25, 50, 75])
        out.append(
            [participant, trial, mode, len(mine), _cell(median), _cell(q1), _cell(q3)]
            + [_cell(_nanmedian(usage[:, k])) for k in range(3)]
        )
    return _write(path, TRIAL_COLUMNS, out)


def curve_bands(rows: Sequence[TargetRow]) -> dict[str, FloatArray]:
    """Median and quartiles of b(t) and j(t) over the dual targets kept: arrays (3 stats,
    CURVE_POINTS, 3 axes) under "b" and "j", and the count of targets per axis under "n"."""
    bands: dict[str, FloatArray] = {}
    for name in ("b", "j"):
        curves = [row.b_curve if name == "b" else row.j_curve for row in rows]
        stack = np.array([c for c in curves if c is not None]).reshape(-1, CURVE_POINTS, 3)
        if stack.shape[0] == 0:
            bands[name] = np.full((3, CURVE_POINTS, 3), np.nan)
            bands["n"] = np.zeros(3)
            continue
        with warnings.catch_warnings():  # an axis the 2 cm rule left out at every target: NaN
            warnings.simplefilter("ignore", RuntimeWarning)
            bands[name] = np.nanpercentile(stack, [50, 25, 75], axis=0)
        bands["n"] = np.isfinite(stack[:, -1, :]).sum(axis=0).astype(np.float64)
    return bands


def write_curves(path: Path, bands: dict[str, FloatArray]) -> Path:
    """``curves.csv``: the median and quartile curves of b(t) and j(t) per axis."""
    out = []
    for k, axis in enumerate(AXES):
        for i, s in enumerate(CURVE_GRID):
            b, j = bands["b"][:, i, k], bands["j"][:, i, k]
            out.append([_cell(s), axis, *map(_cell, b), *map(_cell, j), int(bands["n"][k])])
    return _write(path, CURVE_COLUMNS, out)
