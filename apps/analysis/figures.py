"""The paper's figures, drawn with matplotlib (Agg: no display needed), each as PNG and PDF.

Box plots show the median, the quartiles and whiskers at 1.5 times the interquartile range (points
beyond drawn as dots); a bracket with ``*`` (p < 0.05) or ``**`` (p < 0.005, corrected) marks a
significant difference of :mod:`apps.analysis.statistics`; differences not significant are not marked.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # no display: files only (the imports below come after it)
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from apps.analysis.metrics import FloatArray
from apps.analysis.questionnaire import Answers
from apps.analysis.statistics import REACHED_FAMILY, TBD_NAMES, TestResult, modes_present
from apps.analysis.tables import AXES, CURVE_GRID, TargetRow, TrialCount
from common.vocabulary import PAPER_MODES
from daemon.session.schedule import MODE_TITLES

# The paper's modes, and the two beyond it; each figure shows the modes present in its data.
MODE_COLOURS = {
    "joystick": "#d62728",
    "body": "#1f77b4",
    "dual": "#2ca02c",
    "mixed": "#9467bd",
    "bubble": "#ff7f0e",
}
DPI = 110


def _finite(values: Sequence[float] | FloatArray) -> FloatArray:
    array = np.asarray(values, dtype=np.float64)
    return array[np.isfinite(array)]


def _bracket(ax: Axes, x1: float, x2: float, y: float, mark: str, tick: float) -> None:
    """A bracket from ``x1`` to ``x2`` at height ``y`` (its feet ``tick`` lower), the mark above it."""
    ax.plot([x1, x1, x2, x2], [y - tick, y, y, y - tick], color="black", linewidth=0.8)
    ax.text((x1 + x2) / 2, y, mark, ha="center", va="bottom", fontsize=9)


def _grouped_boxes(
    ax: Axes,
    groups: Sequence[str],
    series: Sequence[str],
    values: dict[tuple[str, str], FloatArray],
    colours: dict[str, str],
    marks: dict[str, list[tuple[str, str, str]]] | None = None,
) -> None:
    """Boxes of ``values[(group, series)]`` side by side per group, and per group the brackets
    ``(series_a, series_b, mark)`` of ``marks[group]``."""
    width = 0.8 / max(len(series), 1)
    top = max((float(np.max(v)) for v in values.values() if v.size), default=1.0)
    bottom = min((float(np.min(v)) for v in values.values() if v.size), default=0.0)
    step = 0.07 * (top - bottom if top > bottom else 1.0)
    for g, group in enumerate(groups):
        for s, name in enumerate(series):
            data = values.get((group, name), np.empty(0))
            if data.size == 0:
                continue
            x = g + (s - (len(series) - 1) / 2) * width
            box = ax.boxplot([data], positions=[x], widths=width * 0.85, patch_artist=True, sym=".")
            for patch in box["boxes"]:
                patch.set_facecolor(colours[name])
                patch.set_alpha(0.6)
        level = top + step
        for a, b, mark in (marks or {}).get(group, []):
            xa = g + (series.index(a) - (len(series) - 1) / 2) * width
            xb = g + (series.index(b) - (len(series) - 1) / 2) * width
            _bracket(ax, xa, xb, level, mark, 0.3 * step)
            level += step
    ax.set_xticks(range(len(groups)), list(groups))
    ax.set_xlim(-0.6, len(groups) - 0.4)
    handles = [Rectangle((0, 0), 1, 1, color=colours[name], alpha=0.6) for name in series]
    labels = [MODE_TITLES.get(name, name) for name in series]
    ax.legend(handles, labels, loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=8)  # clear of the marks
    ax.grid(axis="y", alpha=0.3)


def _marks(tests: Sequence[TestResult], family: str, quantity: str) -> list[tuple[str, str, str]]:
    return [
        (t.sample_a, t.sample_b, t.mark)
        for t in tests
        if t.family == family and t.quantity == quantity and t.test == "mann-whitney-u" and t.mark
    ]


def _save(figure: Figure, out: Path, name: str) -> list[Path]:
    figure.tight_layout()
    paths = [out / f"{name}.png", out / f"{name}.pdf"]
    figure.savefig(paths[0], dpi=DPI)
    figure.savefig(paths[1])
    plt.close(figure)
    return paths


def completion_time_per_participant(
    rows: Sequence[TargetRow], tests: Sequence[TestResult], out: Path
) -> list[Path]:
    participants = list(dict.fromkeys(row.participant for row in rows))
    groups = [*participants, "all"]
    modes = modes_present([row.mode for row in rows])
    values = {
        (group, mode): _finite(
            [r.completion_time_s for r in rows if r.mode == mode and group in ("all", r.participant)]
        )
        for group in groups
        for mode in modes
    }
    width = 0.7 * len(groups) * max(1.0, len(modes) / 3) + 2  # the paper's look with three modes
    figure, ax = plt.subplots(figsize=(max(6.0, width), 4.0))
    _grouped_boxes(
        ax, groups, modes, values, MODE_COLOURS, {"all": _marks(tests, "modes", "completion_time_s")}
    )
    ax.set_xlabel("participant")
    ax.set_ylabel("completion time per target [s]")
    ax.set_title("Completion time per target, per mode and participant")
    return _save(figure, out, "completion_time_per_participant")


def total_body_displacement(
    rows: Sequence[TargetRow], tests: Sequence[TestResult], out: Path, rotation: bool
) -> list[Path]:
    components = range(3, 6) if rotation else range(3)
    labels = ["alpha", "beta", "gamma"] if rotation else ["X", "Y", "Z"]
    scale = 1.0 if rotation else 100.0  # translation in cm, as the paper's figure
    modes = modes_present([row.mode for row in rows])
    values = {
        (label, mode): _finite([r.tbd[k] * scale for r in rows if r.mode == mode])
        for k, label in zip(components, labels, strict=True)
        for mode in modes
    }
    marks = {label: _marks(tests, "modes", TBD_NAMES[k]) for k, label in zip(components, labels, strict=True)}
    figure, ax = plt.subplots(figsize=(6.5 if len(modes) <= 3 else 8.5, 4.0))
    _grouped_boxes(ax, labels, modes, values, MODE_COLOURS, marks)
    ax.set_xlabel("rotation component in E_H(t0)" if rotation else "axis of E_H(t0)")
    ax.set_ylabel("TBD per target [rad]" if rotation else "TBD per target [cm]")
    ax.set_title("Total body displacement per target, " + ("rotation" if rotation else "translation"))
    return _save(figure, out, "tbd_rotation" if rotation else "tbd_translation")


def questionnaires(answers: Sequence[Answers], tests: Sequence[TestResult], out: Path) -> list[Path]:
    groups = [f"Q{q + 1}" for q in range(6)]
    modes = modes_present([a.mode for a in answers]) or PAPER_MODES
    values = {
        (f"Q{q + 1}", mode): _finite([a.answers[q] for a in answers if a.mode == mode])
        for q in range(6)
        for mode in modes
    }
    marks = {f"Q{q + 1}": _marks(tests, "modes", f"q{q + 1}") for q in range(6)}
    figure, ax = plt.subplots(figsize=(8.0, 4.0))
    _grouped_boxes(ax, groups, modes, values, MODE_COLOURS, marks)
    ax.set_xlabel("question")
    ax.set_ylabel("answer [-3 very little ... 3 very much]")
    simulated = " (simulated answers)" if any(a.simulated for a in answers) else ""
    ax.set_title(f"Questionnaires, {len({a.participant for a in answers})} participants{simulated}")
    return _save(figure, out, "questionnaires")


def control_distribution(bands: dict[str, FloatArray], out: Path, mode: str = "dual") -> list[Path]:
    """b(t) and j(t) per axis of one mode where two inputs act (``control_distribution.png`` for dual
    mode, as the paper's; ``control_distribution_mixed.png`` for mixed mode)."""
    figure, axes = plt.subplots(1, 3, figsize=(10.0, 3.4), sharey=True)
    for k, (ax, axis) in enumerate(zip(axes, AXES, strict=True)):
        for name, colour, label in (("b", "#1f77b4", "body b(t)"), ("j", "#d62728", "joystick j(t)")):
            median, q1, q3 = bands[name][0][:, k], bands[name][1][:, k], bands[name][2][:, k]
            ax.plot(CURVE_GRID, median, color=colour, label=label)
            ax.fill_between(CURVE_GRID, q1, q3, color=colour, alpha=0.2, linewidth=0)
        ax.set_title(f"{axis.upper()} ({int(bands['n'][k])} targets)")
        ax.set_xlabel("normalised time (t - t0) / (tf - t0)")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("share of the displacement delta(tf) [-]")
    axes[0].legend(fontsize=8)
    figure.suptitle(f"Control distribution in {mode} mode: median, band 25th to 75th percentile")
    return _save(figure, out, "control_distribution" if mode == "dual" else f"control_distribution_{mode}")


def completion_time_per_trial(
    rows: Sequence[TargetRow], tests: Sequence[TestResult], out: Path
) -> list[Path]:
    trials = list(dict.fromkeys(r.trial for r in sorted(rows, key=lambda r: _trial_order(r.trial, rows))))
    figure, ax = plt.subplots(figsize=(max(6.0, 1.0 * len(trials) + 1), 4.2))
    data = [_finite([r.completion_time_s for r in rows if r.trial == trial]) for trial in trials]
    mode_of = {r.trial: r.mode for r in rows}
    present = [k for k, d in enumerate(data) if d.size]
    box = ax.boxplot([data[k] for k in present], positions=present, patch_artist=True, sym=".")
    for patch, k in zip(box["boxes"], present, strict=True):
        patch.set_facecolor(MODE_COLOURS[mode_of[trials[k]]])
        patch.set_alpha(0.6)
    top = max((float(np.max(d)) for d in data if d.size), default=1.0)
    level, step = top * 1.05, top * 0.07
    families = ("first against later trials", "last trials against the last joystick trial")
    for t in tests:
        if t.family in families and t.test == "mann-whitney-u" and t.mark:
            _bracket(ax, trials.index(t.sample_a), trials.index(t.sample_b), level, t.mark, 0.3 * step)
            level += step
    ax.set_xticks(range(len(trials)), trials)
    ax.set_xlabel("trial")
    ax.set_ylabel("completion time per target [s]")
    ax.set_title("Completion time per target, per trial")
    ax.grid(axis="y", alpha=0.3)
    return _save(figure, out, "completion_time_per_trial")


def _trial_order(trial: str, rows: Sequence[TargetRow]) -> int:
    """Schedule order of a trial name: the first row's position among the rows of that name."""
    for k, row in enumerate(rows):
        if row.trial == trial:
            return k
    return len(rows)


def body_usage(rows: Sequence[TargetRow], tests: Sequence[TestResult], out: Path) -> list[Path]:
    def order(name: str) -> tuple[int, int]:
        return (0 if name.startswith("Dual ") else 1, int(name.split()[-1]))

    # Dual trials in blues (the paper's figure); mixed trials, where two inputs act too, in purples.
    duals = sorted({r.trial for r in rows if r.mode in ("dual", "mixed")}, key=order)
    blues = iter(("#9ecae1", "#2171b5", "#08306b", "#6baed6", "#c6dbef", "#4292c6"))
    purples = iter(("#bcbddc", "#6a51a3", "#3f007d", "#9e9ac8", "#dadaeb", "#807dba"))
    colours = {name: next(blues if name.startswith("Dual ") else purples, "#999999") for name in duals}
    groups = [axis.upper() for axis in AXES]
    values = {
        (axis.upper(), trial): _finite([100.0 * r.b_tf[k] for r in rows if r.trial == trial])
        for k, axis in enumerate(AXES)
        for trial in duals
    }
    marks = {
        axis.upper(): [
            (t.sample_a, t.sample_b, t.mark)
            for t in tests
            if t.quantity == f"b_{axis}" and t.test == "mann-whitney-u" and t.mark
        ]
        for axis in AXES
    }
    figure, ax = plt.subplots(figsize=(6.0, 4.0))
    _grouped_boxes(ax, groups, duals, values, colours, marks)
    ax.set_xlabel("axis of E_H(t0)")
    ax.set_ylabel("body usage b(tf) [%]")
    ax.set_title(
        "Body usage per dual trial"
        if all(n.startswith("Dual ") for n in duals)
        else "Body usage per trial where two inputs act"
    )
    return _save(figure, out, "body_usage")


def targets_reached(counts: Sequence[TrialCount], tests: Sequence[TestResult], out: Path) -> list[Path]:
    """The share of targets reached per mode: a bar for all participants pooled, a dot per
    participant, and the brackets of Fisher's exact tests (drawn only when targets were missed)."""
    modes = modes_present([c.mode for c in counts])
    figure, ax = plt.subplots(figsize=(1.3 * len(modes) + 2.5, 4.0))
    for x, mode in enumerate(modes):
        mine = [c for c in counts if c.mode == mode]
        reached, total = sum(c.reached for c in mine), sum(c.reached + c.missed for c in mine)
        ax.bar(x, 100.0 * reached / max(total, 1), color=MODE_COLOURS[mode], alpha=0.6, width=0.6)
        per_participant: dict[str, list[int]] = {}
        for c in mine:
            tally = per_participant.setdefault(c.participant, [0, 0])
            tally[0] += c.reached
            tally[1] += c.reached + c.missed
        shares = [100.0 * r / max(t, 1) for r, t in per_participant.values()]
        spread = np.linspace(-0.15, 0.15, len(shares)) if len(shares) > 1 else np.zeros(1)
        ax.plot(x + spread, shares, "k.", markersize=5)
        ax.text(x, 2.0, f"{reached}/{total}", ha="center", va="bottom", fontsize=8)
    level = 104.0
    for t in tests:
        if t.family == REACHED_FAMILY and t.mark:
            _bracket(ax, modes.index(t.sample_a), modes.index(t.sample_b), level, t.mark, 2.0)
            level += 6.0
    ax.set_xticks(range(len(modes)), [MODE_TITLES[m] for m in modes])
    ax.set_ylim(0.0, max(110.0, level + 4.0))
    ax.set_yticks(range(0, 101, 20))  # the brackets' room above 100 % is no share
    ax.set_ylabel("targets reached [%]")
    ax.set_title("Targets reached per mode (bar: pooled; dots: participants)")
    ax.grid(axis="y", alpha=0.3)
    return _save(figure, out, "targets_reached")
