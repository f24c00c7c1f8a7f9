"""``report.md``: the results section of a study from its recordings, beside the paper's own figures.

The table puts each figure the paper publishes (its "Results") beside the same quantity of this
data; then every significant difference, the figures (PNG, embedded), and where the CSV files are.
Simulated participants and simulated questionnaire answers are said so at the top. When the data
holds modes beyond the paper's or missed targets, the report has three sections more
(:mod:`apps.analysis.report_modes`): every mode in the same metrics, the new modes against dual and
body mode, and which tests compare which modes.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from apps.analysis.metrics import FloatArray
from apps.analysis.questionnaire import Answers
from apps.analysis.report_modes import beyond_the_paper, every_mode_figures, extended
from apps.analysis.statistics import COMPARISONS, TestResult
from apps.analysis.tables import AXES, TargetRow, TrialCount

FIGURES = (
    (
        "completion_time_per_participant",
        "Completion time per target, per mode and participant (paper Fig. 3)",
    ),
    ("tbd_translation", "TBD per target in translation [cm] (paper Fig. 4)"),
    ("tbd_rotation", "TBD per target in rotation [rad] (paper Fig. 5)"),
    ("questionnaires", "Questionnaire answers per mode (paper Fig. 6)"),
    ("control_distribution", "Control distribution b(t), j(t) in dual mode (paper Fig. 7)"),
    ("completion_time_per_trial", "Completion time per trial (paper Fig. 8)"),
    ("body_usage", "Body usage b(tf) per dual trial (paper Fig. 9)"),
)
PAPER_B_TF = {"Dual 1": (0.73, 0.72, 0.76), "Dual 2": (0.86, 0.85, 0.85)}
PAPER_TRIAL_MEDIANS_S = {"Body 2": 5.4, "Dual 2": 6.3, "Joystick 3": 6.0}


def _median(values: Sequence[float] | FloatArray) -> float:
    array = np.asarray(values, dtype=np.float64)
    array = array[np.isfinite(array)]
    return float(np.median(array)) if array.size else float("nan")


def _number(value: float, digits: int = 2) -> str:
    return "n/a" if not np.isfinite(value) else f"{value:.{digits}f}"


def _test(tests: Sequence[TestResult], quantity: str, a: str, b: str) -> TestResult | None:
    for t in tests:
        if t.test == "mann-whitney-u" and t.quantity == quantity and {t.sample_a, t.sample_b} == {a, b}:
            return t
    return None


def _verdict(test: TestResult | None) -> str:
    if test is None or not np.isfinite(test.p_corrected):
        return "not tested"
    mark = f" {test.mark}" if test.mark else ", not significant"
    return f"p = {test.p_corrected:.2g}{mark}"


def paper_table(
    rows: Sequence[TargetRow], answers: Sequence[Answers], tests: Sequence[TestResult]
) -> list[str]:
    """The Markdown table of the paper's published figures beside this data's."""
    by_mode = {
        m: _median([r.completion_time_s for r in rows if r.mode == m]) for m in ("joystick", "body", "dual")
    }
    by_trial = {
        t: _median([r.completion_time_s for r in rows if r.trial == t]) for t in PAPER_TRIAL_MEDIANS_S
    }
    faster = 1.0 - by_mode["body"] / np.nanmean([by_mode["joystick"], by_mode["dual"]])
    lines = [
        "| quantity | paper | this data |",
        "|---|---|---|",
        f"| median completion time per target, Joystick / Body / Dual [s] | body about 10 % faster than the "
        f"others (p < 0.005) | {_number(by_mode['joystick'])} / {_number(by_mode['body'])} / "
        f"{_number(by_mode['dual'])} (body {100 * faster:.0f} % faster; body-joystick "
        f"{_verdict(_test(tests, 'completion_time_s', 'joystick', 'body'))}) |",
    ]
    for trial, paper_s in PAPER_TRIAL_MEDIANS_S.items():
        lines.append(f"| median completion time, {trial} [s] | {paper_s} | {_number(by_trial[trial])} |")
    lines.append(
        "| Body 2 against Joystick 3 | Body 2 faster (5.4 against 6.0 s) | "
        f"{_number(by_trial['Body 2'])} against {_number(by_trial['Joystick 3'])} s, "
        f"{_verdict(_test(tests, 'completion_time_s', 'Body 2', 'Joystick 3'))} |"
    )
    lines.append(
        "| Dual 2 against Joystick 3 | no significant difference | "
        f"{_verdict(_test(tests, 'completion_time_s', 'Dual 2', 'Joystick 3'))} |"
    )
    for trial, paper in PAPER_B_TF.items():
        ours = [_median([r.b_tf[k] for r in rows if r.trial == trial]) for k in range(3)]
        lines.append(
            f"| b(tf) median X / Y / Z, {trial} | {' / '.join(f'{v:.2f}' for v in paper)} | "
            f"{' / '.join(_number(v) for v in ours)} |"
        )
    for axis in AXES:
        paper_rise = "significant rise" if axis != "z" else "no significant rise"
        lines.append(
            f"| b(tf) {axis.upper()}, Dual 1 against Dual 2 | {paper_rise}"
            f" | {_verdict(_test(tests, f'b_{axis}', 'Dual 1', 'Dual 2'))} |"
        )
    tbd = {
        m: np.array([_median([r.tbd[k] for r in rows if r.mode == m]) for k in range(6)])
        for m in ("joystick", "body", "dual")
    }
    with np.errstate(divide="ignore", invalid="ignore"):
        body_ratio, dual_ratio = tbd["body"] / tbd["joystick"], tbd["dual"] / tbd["joystick"]
    lines.append(
        "| TBD median, Body / Joystick, per component | 3 to 6 times | "
        f"{_number(float(np.nanmin(body_ratio)), 1)} to {_number(float(np.nanmax(body_ratio)), 1)} times |"
    )
    lines.append(
        "| TBD median, Dual / Joystick, per component | 3 to 4 times | "
        f"{_number(float(np.nanmin(dual_ratio)), 1)} to {_number(float(np.nanmax(dual_ratio)), 1)} times |"
    )
    q6 = [float(a.answers[5]) for a in answers]
    lines.append(
        f"| mean global score (Q6), all modes | +1.8 | {_number(float(np.mean(q6)) if q6 else np.nan, 1)} |"
    )
    lines.append(
        "| Q1 (physical effort), Body against Joystick | Body higher, p < 0.005 | "
        f"{_verdict(_test(tests, 'q1', 'joystick', 'body'))} |"
    )
    lines.append(
        "| Q5 (extension of oneself), Body against Joystick | Body higher, p < 0.05 | "
        f"{_verdict(_test(tests, 'q5', 'joystick', 'body'))} |"
    )
    return lines


def write_report(
    path: Path,
    rows: Sequence[TargetRow],
    answers: Sequence[Answers],
    tests: Sequence[TestResult],
    sources: Sequence[str],
    simulated_participants: bool,
    counts: Sequence[TrialCount] = (),
) -> Path:
    """Write ``report.md`` beside the figures and CSV files it names."""
    participants = sorted({r.participant for r in rows})
    lines = ["# Results", ""]
    if simulated_participants:
        lines += [
            "**Simulated participants**: the recordings' body input is the loopback backend's simulated "
            "participant, not a person (a `bodylink campaign`: see its participants.csv).",
            "",
        ]
    if any(a.simulated for a in answers):
        lines += [
            "**The questionnaire answers are simulated**, drawn from each simulated participant's model.",
            "",
        ]
    lines += [
        f"{len(participants)} participants, {len(rows)} targets, "
        f"{len({(r.participant, r.trial) for r in rows})} trials, from {len(sources)} session folders or "
        "recordings; "
        f"{len(answers)} questionnaires.",
        "",
        *beyond_the_paper(rows, tests, counts),
        "## The paper's figures beside this data's",
        "",
        *paper_table(rows, answers, tests),
        "",
        "## Significant differences (corrected p: * < 0.05, ** < 0.005)",
        "",
        "| family | quantity | a | b | n | U | p | corrected | |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for t in tests:
        if t.test in COMPARISONS and t.mark:
            statistic = f"{t.statistic:.0f}" if t.test == "mann-whitney-u" else f"OR {t.statistic:.2g}"
            lines.append(
                f"| {t.family} | {t.quantity} | {t.sample_a} | {t.sample_b} | {t.n_a} / {t.n_b} | "
                f"{statistic} | {t.p:.2g} | {t.p_corrected:.2g} (x{t.correction}) | {t.mark} |"
            )
    normal = [t for t in tests if t.test == "shapiro-wilk" and np.isfinite(t.p)]
    not_normal = sum(t.p < 0.05 for t in normal)
    lines += [
        "",
        f"Shapiro-Wilk: {not_normal} of {len(normal)} samples not normal at p < 0.05 (hence Mann-Whitney U); "
        "every test, with its statistic, p-values and sample sizes, is in tests.csv.",
        "",
        "## Figures",
        "",
    ]
    for name, caption in (*FIGURES, *every_mode_figures(rows, counts)):
        lines += [f"### {caption}", "", f"![{caption}]({name}.png)", "", f"PDF: [{name}.pdf]({name}.pdf)", ""]
    lines += [
        "## Files",
        "",
        "- `targets.csv`: one row per target (completion time, TBD, b and j at tf in dual trials)",
        "- `trials.csv`: one row per trial of each participant (median and quartiles, body usage)",
        "- `curves.csv`: the median and quartile curves of b(t), j(t) per axis",
        "- `tests.csv`: every statistical test",
        "",
    ]
    if extended(rows, counts):
        lines[-1:-1] = ["- `reached.csv`: per participant and trial, the targets reached and missed"]
    if any(r.mode == "mixed" for r in rows):
        lines[-1:-1] = ["- `curves_mixed.csv`: b(t), j(t) in mixed mode, as `curves.csv`"]
    path.write_text("\n".join(lines), encoding="utf-8")
    return path
