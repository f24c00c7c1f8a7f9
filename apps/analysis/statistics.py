"""The paper's statistics: Shapiro-Wilk for normality, two-sided Mann-Whitney U for comparisons.

"When 2 comparisons were made using the same data, a Bonferroni correction of 2 was applied": within a
family of comparisons, each test's p-value is multiplied by the number of comparisons its more used
sample serves in (modes against each other: each mode serves in two, so 2; Body 1 against Body 2
alone: 1), capped at 1. Marks: ``*`` for a corrected p < 0.05, ``**`` for p < 0.005.

The comparisons (:func:`paper_tests`): the modes present against each other, every pair, for the
completion time, each TBD component and each question (the paper's three: three pairs, each mode in
two; with the two modes beyond the paper, ten pairs, each mode in four, so a correction of 4); the
first trial of each mode against its later ones, and the last trial of every other mode against the
last joystick trial (the paper's: Body 2 and Dual 2 against Joystick 3), for the completion time;
the first against the last dual trial (and mixed trial) for b(tf) per axis. Every sample compared
also gets a Shapiro-Wilk row. Samples are the targets pooled over participants (the questionnaires:
one answer per participant and mode).

When targets were missed (a session's ``target_time_limit_s``; never in the paper), the completion
times above are those of the targets reached only, and two families more compare the modes, every
pair: the share of targets reached (Fisher's exact test on reached and missed counts, its statistic
the odds ratio), and the completion time with each missed target counted as the time it was shown
(the limit: slower than any target reached, which is all a rank test uses of it).
"""

from __future__ import annotations

import csv
import itertools
import math
import warnings
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import stats

from apps.analysis.metrics import FloatArray
from apps.analysis.questionnaire import Answers
from apps.analysis.tables import AXES, TargetRow, TrialCount
from common.vocabulary import MODES as ALL_MODES
from common.vocabulary import PAPER_MODES
from daemon.session.schedule import MODE_TITLES

MODES = PAPER_MODES
MODE_PAIRS = (("joystick", "body"), ("joystick", "dual"), ("body", "dual"))
COMPARISONS = ("mann-whitney-u", "fisher-exact")  # the tests that compare two samples
MISSED_FAMILY = "modes, missed targets counted at their time shown"
REACHED_FAMILY = "modes, targets reached"
TBD_NAMES = ("tbd_x_m", "tbd_y_m", "tbd_z_m", "tbd_alpha_rad", "tbd_beta_rad", "tbd_gamma_rad")
TEST_COLUMNS = (
    "family", "quantity", "test", "sample_a", "sample_b", "n_a", "n_b",
    "statistic", "p", "correction", "p_corrected", "mark",
)  # fmt: skip


@dataclass(frozen=True, slots=True)
class TestResult:
    """One statistical test (a Shapiro-Wilk row has no ``sample_b`` and ``n_b`` 0)."""

    family: str
    quantity: str
    test: str
    sample_a: str
    sample_b: str
    n_a: int
    n_b: int
    statistic: float
    p: float
    correction: int
    p_corrected: float

    @property
    def mark(self) -> str:
        """The significance mark of a comparison (a normality test is no difference: none)."""
        return significance_mark(self.p_corrected) if self.test in COMPARISONS else ""


def modes_present(modes: Sequence[str]) -> tuple[str, ...]:
    """The control modes among ``modes``, in the vocabulary's order (the paper's three first)."""
    present = set(modes)
    return tuple(mode for mode in ALL_MODES if mode in present)


def mode_pairs(modes: Sequence[str]) -> list[tuple[str, str]]:
    """Every pair of the modes present, in order: for the paper's three, :data:`MODE_PAIRS`."""
    return list(itertools.combinations(modes_present(modes), 2))


def significance_mark(p: float) -> str:
    """``**`` below 0.005, ``*`` below 0.05, else empty (NaN: empty)."""
    return "**" if p < 0.005 else "*" if p < 0.05 else ""


def _finite(values: FloatArray) -> FloatArray:
    array = np.asarray(values, dtype=np.float64)
    return array[np.isfinite(array)]


def compare(
    family: str, quantity: str, samples: Mapping[str, FloatArray], pairs: Sequence[tuple[str, str]]
) -> list[TestResult]:
    """Two-sided Mann-Whitney U for each pair present, Bonferroni-corrected within the family."""
    pairs = [(a, b) for a, b in pairs if a in samples and b in samples]
    uses = Counter(name for pair in pairs for name in pair)
    out = []
    for a, b in pairs:
        x, y = _finite(samples[a]), _finite(samples[b])
        correction = max(uses[a], uses[b])
        statistic, p = math.nan, math.nan
        if x.size and y.size:
            result = stats.mannwhitneyu(x, y, alternative="two-sided")
            statistic, p = float(result.statistic), float(result.pvalue)
        corrected = min(1.0, p * correction) if math.isfinite(p) else math.nan
        out.append(
            TestResult(
                family, quantity, "mann-whitney-u", a, b, x.size, y.size, statistic, p, correction, corrected
            )
        )
    return out


def normality(family: str, quantity: str, samples: Mapping[str, FloatArray]) -> list[TestResult]:
    """Shapiro-Wilk for each sample (NaN with fewer than 3 values)."""
    out = []
    for name, values in samples.items():
        x = _finite(values)
        statistic, p = math.nan, math.nan
        if x.size >= 3 and np.ptp(x) > 0.0:
            with warnings.catch_warnings():  # over 5000 values scipy warns its p is approximate
                warnings.simplefilter("ignore", UserWarning)
                result = stats.shapiro(x)
            statistic, p = float(result.statistic), float(result.pvalue)
        out.append(TestResult(family, quantity, "shapiro-wilk", name, "", x.size, 0, statistic, p, 1, p))
    return out


def _by(rows: Sequence[TargetRow], key: str, values: Sequence[float]) -> dict[str, FloatArray]:
    groups: dict[str, list[float]] = {}
    for row, value in zip(rows, values, strict=True):
        groups.setdefault(getattr(row, key), []).append(value)
    return {name: np.array(group) for name, group in groups.items()}


def trial_pairs(trial_names: Sequence[str]) -> tuple[list[tuple[str, str]], list[tuple[str, str]]]:
    """The learning comparisons (first trial of a mode against each later one) and the final ones
    (the last body and dual trials against the last joystick trial), from the trial names present."""
    by_mode: dict[str, list[str]] = {}
    for name in trial_names:
        by_mode.setdefault(name.rsplit(" ", 1)[0], []).append(name)
    ordered = {
        mode: sorted(names, key=lambda n: int(n.rsplit(" ", 1)[-1])) for mode, names in by_mode.items()
    }
    learning = [(names[0], later) for names in ordered.values() for later in names[1:]]
    final = []
    if "Joystick" in ordered:
        others = [MODE_TITLES[mode] for mode in ALL_MODES if mode != "joystick"]
        final = [(ordered[m][-1], ordered["Joystick"][-1]) for m in others if m in ordered]
    return learning, final


def reached_tests(counts: Sequence[TrialCount]) -> list[TestResult]:
    """Fisher's exact test on the targets reached and missed of each pair of modes, two-sided,
    Bonferroni-corrected as :func:`compare` (statistic: the odds ratio of reaching)."""
    totals: dict[str, list[int]] = {}
    for count in counts:
        total = totals.setdefault(count.mode, [0, 0])
        total[0] += count.reached
        total[1] += count.missed
    pairs = mode_pairs(list(totals))
    uses = Counter(name for pair in pairs for name in pair)
    out = []
    for a, b in pairs:
        table = [totals[a], totals[b]]
        result = stats.fisher_exact(table, alternative="two-sided")
        statistic, p = float(result.statistic), float(result.pvalue)
        correction = max(uses[a], uses[b])
        n_a, n_b = sum(totals[a]), sum(totals[b])
        out.append(
            TestResult(
                REACHED_FAMILY, "reached", "fisher-exact", a, b, n_a, n_b, statistic, p, correction,
                min(1.0, p * correction),
            )
        )  # fmt: skip
    return out


def paper_tests(
    rows: Sequence[TargetRow], answers: Sequence[Answers], counts: Sequence[TrialCount] = ()
) -> list[TestResult]:
    """Every test of the paper on these targets and questionnaires, for the modes present, and when
    ``counts`` has missed targets the two families of those (see the module docstring)."""
    out: list[TestResult] = []
    pairs = mode_pairs([row.mode for row in rows])

    def both(
        family: str, quantity: str, samples: dict[str, FloatArray], pairs: Sequence[tuple[str, str]]
    ) -> None:
        used = {name for pair in pairs for name in pair}
        out.extend(normality(family, quantity, {k: v for k, v in samples.items() if k in used}))
        out.extend(compare(family, quantity, samples, pairs))

    times = [row.completion_time_s for row in rows]
    both("modes", "completion_time_s", _by(rows, "mode", times), pairs)
    for k, name in enumerate(TBD_NAMES):
        both("modes", name, _by(rows, "mode", [row.tbd[k] for row in rows]), pairs)
    answer_pairs = mode_pairs([entry.mode for entry in answers])
    for q in range(6):
        samples: dict[str, list[float]] = {}
        for entry in answers:
            samples.setdefault(entry.mode, []).append(float(entry.answers[q]))
        both("modes", f"q{q + 1}", {m: np.array(v) for m, v in samples.items()}, answer_pairs)
    per_trial = _by(rows, "trial", times)
    learning, final = trial_pairs(list(per_trial))
    both("first against later trials", "completion_time_s", per_trial, learning)
    both("last trials against the last joystick trial", "completion_time_s", per_trial, final)
    for mode in ("dual", "mixed"):
        prefix = f"{MODE_TITLES[mode]} "
        mode_trials = sorted(
            (name for name in per_trial if name.startswith(prefix)), key=lambda n: int(n.split()[-1])
        )
        if len(mode_trials) >= 2:
            first_last = [(mode_trials[0], mode_trials[-1])]
            for k, axis in enumerate(AXES):
                usage = _by(rows, "trial", [row.b_tf[k] for row in rows])
                both(f"body usage, first against last {mode} trial", f"b_{axis}", usage, first_last)
    if any(count.missed for count in counts):
        with_missed = _by(rows, "mode", times)
        for count in counts:
            extra = np.array(count.missed_shown_s)
            with_missed[count.mode] = np.concatenate([with_missed.get(count.mode, np.empty(0)), extra])
        both(MISSED_FAMILY, "completion_time_s", with_missed, mode_pairs(list(with_missed)))
        out.extend(reached_tests(counts))
    return out


def write_tests(path: Path, results: Sequence[TestResult]) -> Path:
    """``tests.csv``: one row per test, the columns of :data:`TEST_COLUMNS`."""

    def cell(value: float) -> str:
        return repr(value) if math.isfinite(value) else ""

    with path.open("w", newline="", encoding="utf-8") as stream:
        writer = csv.writer(stream)
        writer.writerow(TEST_COLUMNS)
        for r in results:
            writer.writerow(
                (r.family, r.quantity, r.test, r.sample_a, r.sample_b, r.n_a, r.n_b, cell(r.statistic),
                 cell(r.p), r.correction, cell(r.p_corrected), r.mark)
            )  # fmt: skip
    return path
