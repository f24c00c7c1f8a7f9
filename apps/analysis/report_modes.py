"""The report's sections for modes beyond the paper's and for missed targets.

Written only when the data has them (a mode other than the paper's three, or a target missed at a
session's ``target_time_limit_s``), so a report of the paper's modes alone is the paper's:

- **Every mode, the same metrics**: per mode, the targets reached of those shown, the completion time
  of the targets reached (median and quartiles), the same with each missed target counted at its
  time shown, the TBD medians, and the body usage b(tf) where two inputs act (dual, mixed).
- **The new modes against dual and body mode**: for mixed and bubble mode, each of the three
  comparisons with its corrected p-value (a question a campaign with a limited-mobility profile asks:
  does either beat dual mode for someone who cannot lean?).
- **Which tests compare which modes**: each family of tests, its pairs and its Bonferroni factor.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from apps.analysis.statistics import (
    COMPARISONS,
    MISSED_FAMILY,
    REACHED_FAMILY,
    TestResult,
    modes_present,
)
from apps.analysis.tables import TargetRow, TrialCount
from common.vocabulary import PAPER_MODES
from daemon.session.schedule import MODE_TITLES

NEW_MODES = ("mixed", "bubble")
AGAINST = ("dual", "body")  # what the new modes are set against: the paper's modes that use the body


def extended(rows: Sequence[TargetRow], counts: Sequence[TrialCount]) -> bool:
    """The data has a mode beyond the paper's, or a missed target."""
    modes = {r.mode for r in rows} | {c.mode for c in counts}
    return bool(modes - set(PAPER_MODES)) or any(c.missed for c in counts)


def every_mode_figures(rows: Sequence[TargetRow], counts: Sequence[TrialCount]) -> list[tuple[str, str]]:
    """The figures beyond the paper's that the analysis drew: (file stem, caption)."""
    out = []
    if any(r.mode == "mixed" for r in rows):
        out.append(("control_distribution_mixed", "Control distribution b(t), j(t) in mixed mode"))
    if any(c.missed for c in counts):
        out.append(("targets_reached", "Targets reached per mode, of those shown"))
    return out


def _quartiles(values: Sequence[float] | np.ndarray) -> str:
    array = np.asarray(values, dtype=np.float64)
    array = array[np.isfinite(array)]
    if not array.size:
        return "n/a"
    q1, median, q3 = np.percentile(array, [25, 50, 75])
    return f"{median:.2f} ({q1:.2f} to {q3:.2f})"


def _median(values: Sequence[float]) -> str:
    array = np.asarray(values, dtype=np.float64)
    array = array[np.isfinite(array)]
    return "n/a" if not array.size else f"{float(np.median(array)):.2f}"


def _find(tests: Sequence[TestResult], family: str, quantity: str, a: str, b: str) -> TestResult | None:
    for t in tests:
        same = t.family == family and t.quantity == quantity and {t.sample_a, t.sample_b} == {a, b}
        if same and t.test in COMPARISONS:
            return t
    return None


def _p(test: TestResult | None) -> str:
    if test is None or not np.isfinite(test.p_corrected):
        return "not tested"
    return f"p = {test.p_corrected:.2g}{' ' + test.mark if test.mark else ''}"


def mode_table(rows: Sequence[TargetRow], counts: Sequence[TrialCount]) -> list[str]:
    """Every mode present in the same metrics (one Markdown table)."""
    lines = [
        "| mode | trials | targets reached | completion time, reached [s] | completion time, missed at "
        "their time shown [s] | TBD X / Y / Z [cm] | TBD alpha / beta / gamma [rad] | b(tf) X / Y / Z |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for mode in modes_present([r.mode for r in rows] + [c.mode for c in counts]):
        mine = [r for r in rows if r.mode == mode]
        tallies = [c for c in counts if c.mode == mode]
        reached = sum(c.reached for c in tallies)
        shown = reached + sum(c.missed for c in tallies)
        share = f"{reached}/{shown} ({100.0 * reached / shown:.0f} %)" if shown else "n/a"
        times = [r.completion_time_s for r in mine]
        with_missed = times + [s for c in tallies for s in c.missed_shown_s]
        tbd = [_median([100.0 * r.tbd[k] if k < 3 else r.tbd[k] for r in mine]) for k in range(6)]
        usage = (
            " / ".join(_median([r.b_tf[k] for r in mine]) for k in range(3))
            if mode in ("dual", "mixed")
            else "(one input)"
        )
        lines.append(
            f"| {MODE_TITLES[mode]} | {len(tallies)} | {share} | {_quartiles(times)} | "
            f"{_quartiles(with_missed)} | {' / '.join(tbd[:3])} | {' / '.join(tbd[3:])} | {usage} |"
        )
    return lines


def against_table(
    rows: Sequence[TargetRow], tests: Sequence[TestResult], counts: Sequence[TrialCount], modes: Sequence[str]
) -> list[str]:
    """The new modes present against dual and body mode: each comparison's values (the new mode's
    first) and its corrected p-value."""

    def reached(mode: str) -> str:
        mine = [c for c in counts if c.mode == mode]
        hit = sum(c.reached for c in mine)
        return f"{hit}/{hit + sum(c.missed for c in mine)}"

    def times(mode: str, with_missed: bool) -> list[float]:
        missed = [s for c in counts if c.mode == mode for s in c.missed_shown_s] if with_missed else []
        return [r.completion_time_s for r in rows if r.mode == mode] + missed

    lines = [
        "| comparison | targets reached (Fisher) | median completion time, reached [s] (Mann-Whitney U) | "
        "median completion time, missed at their time shown [s] (Mann-Whitney U) |",
        "|---|---|---|---|",
    ]
    for new in (m for m in NEW_MODES if m in modes):
        for old in (m for m in AGAINST if m in modes):
            lines.append(
                f"| {MODE_TITLES[new]} against {MODE_TITLES[old]} | {reached(new)} against {reached(old)}, "
                f"{_p(_find(tests, REACHED_FAMILY, 'reached', new, old))} | "
                f"{_median(times(new, False))} against {_median(times(old, False))}, "
                f"{_p(_find(tests, 'modes', 'completion_time_s', new, old))} | "
                f"{_median(times(new, True))} against {_median(times(old, True))}, "
                f"{_p(_find(tests, MISSED_FAMILY, 'completion_time_s', new, old))} |"
            )
    return lines


def families(tests: Sequence[TestResult]) -> list[str]:
    """Each family of comparisons: the quantities that share the same pairs, the pairs and each one's
    Bonferroni factor (the questionnaires' pairs are those of the modes answered for)."""
    pairs_of: dict[tuple[str, str], dict[str, dict[tuple[str, str], int]]] = {}
    for t in tests:
        if t.test in COMPARISONS:
            by_quantity = pairs_of.setdefault((t.family, t.test), {})
            by_quantity.setdefault(t.quantity, {})[(t.sample_a, t.sample_b)] = t.correction
    lines = []
    for (family, test), by_quantity in pairs_of.items():
        groups: dict[tuple[tuple[tuple[str, str], int], ...], list[str]] = {}
        for quantity, pairs in by_quantity.items():
            groups.setdefault(tuple(pairs.items()), []).append(quantity)
        for pairs_key, quantities in groups.items():
            listed = ", ".join(f"{a} - {b} (x{factor})" for (a, b), factor in pairs_key)
            names = ", ".join(quantities)
            if len(quantities) > 3:
                names = f"{', '.join(quantities[:2])}, ... ({len(quantities)} quantities)"
            lines.append(f"- **{family}**, {test}, {names}: {listed}")
    return lines


def beyond_the_paper(
    rows: Sequence[TargetRow], tests: Sequence[TestResult], counts: Sequence[TrialCount]
) -> list[str]:
    """The three sections (see the module's docstring), or nothing for the paper's modes alone."""
    if not extended(rows, counts):
        return []
    modes = modes_present([r.mode for r in rows] + [c.mode for c in counts])
    lines = [
        "## Every mode, the same metrics",
        "",
        "Completion times and TBD are those of the targets reached; a target missed (shown for the "
        "session's time limit without being validated) is counted apart, and in the fifth column at the "
        "time it was shown (slower than any target reached).",
        "",
        *mode_table(rows, counts),
        "",
    ]
    if any(m in modes for m in NEW_MODES):
        lines += [
            "## The new modes against dual and body mode",
            "",
            "Corrected p-values (Bonferroni within each family: every pair of the modes present).",
            "",
            *against_table(rows, tests, counts, modes),
            "",
        ]
    lines += ["## Which tests compare which modes", "", *families(tests), ""]
    return lines
