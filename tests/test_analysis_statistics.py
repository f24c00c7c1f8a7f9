"""apps.analysis.statistics: the paper's tests, corrections and marks; apps.campaign's participants."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from apps.analysis.report_modes import beyond_the_paper, extended
from apps.analysis.statistics import (
    MISSED_FAMILY,
    MODE_PAIRS,
    REACHED_FAMILY,
    compare,
    mode_pairs,
    normality,
    paper_tests,
    reached_tests,
    significance_mark,
    trial_pairs,
)
from apps.analysis.tables import TargetRow, TrialCount
from apps.campaign.answers import simulated_answers
from apps.campaign.population import PARAMETER_RANGES, draw_participant, draw_population
from apps.campaign.profiles import MOBILITY_PROFILES, ProfileError, mobility_overrides, schedule_modes
from apps.participant.traits import DEFAULT_TRAITS, ParticipantTraits, trial_rank
from common.vocabulary import MODES, PAPER_MODES


def test_marks_at_the_papers_thresholds() -> None:
    assert [significance_mark(p) for p in (0.0049, 0.005, 0.049, 0.05, float("nan"))] == [
        "**",
        "*",
        "*",
        "",
        "",
    ]


def test_modes_against_each_other_are_corrected_by_two_and_match_scipy() -> None:
    rng = np.random.default_rng(5)
    samples = {
        "joystick": rng.normal(6.0, 1.0, 40),
        "body": rng.normal(5.0, 1.0, 40),
        "dual": rng.normal(6.1, 1, 40),
    }
    pairs = [("joystick", "body"), ("joystick", "dual"), ("body", "dual")]
    results = compare("modes", "completion_time_s", samples, pairs)
    assert [r.correction for r in results] == [2, 2, 2]  # each mode serves in two comparisons
    for r in results:
        scipy_result = stats.mannwhitneyu(samples[r.sample_a], samples[r.sample_b], alternative="two-sided")
        assert r.statistic == scipy_result.statistic and r.p == scipy_result.pvalue
        assert r.p_corrected == min(1.0, 2 * r.p)
        assert (r.n_a, r.n_b) == (40, 40)


def test_a_sample_in_one_comparison_is_not_corrected_and_nan_values_are_left_out() -> None:
    first = np.array([0.7, 0.75, np.nan, 0.72, 0.69])
    second = np.array([0.85, 0.9, 0.88, 0.86])
    (result,) = compare("body usage", "b_x", {"Dual 1": first, "Dual 2": second}, [("Dual 1", "Dual 2")])
    assert result.correction == 1 and result.p_corrected == result.p
    assert (result.n_a, result.n_b) == (4, 4)
    assert result.p == stats.mannwhitneyu(first[np.isfinite(first)], second, alternative="two-sided").pvalue


def test_shapiro_wilk_per_sample_and_none_below_three_values() -> None:
    rng = np.random.default_rng(1)
    normal = rng.normal(size=200)
    skewed = rng.exponential(size=200)
    rows = normality("modes", "x", {"normal": normal, "skewed": skewed, "short": np.array([1.0, 2.0])})
    assert rows[0].p == stats.shapiro(normal).pvalue and rows[0].p > 0.05
    assert rows[1].p < 0.005
    assert np.isnan(rows[2].p) and rows[2].n_a == 2


def test_the_trial_comparisons_are_the_papers() -> None:
    names = ["Joystick 1", "Body 1", "Dual 1", "Joystick 2", "Body 2", "Dual 2", "Joystick 3"]
    learning, final = trial_pairs(names)
    assert sorted(learning) == sorted(
        [
            ("Joystick 1", "Joystick 2"),
            ("Joystick 1", "Joystick 3"),
            ("Body 1", "Body 2"),
            ("Dual 1", "Dual 2"),
        ]
    )
    assert final == [("Body 2", "Joystick 3"), ("Dual 2", "Joystick 3")]
    rng = np.random.default_rng(2)
    samples = {name: rng.normal(size=10) for name in names}
    corrections = {
        (r.sample_a, r.sample_b): r.correction for r in compare("learning", "t", samples, learning)
    }
    assert corrections[("Joystick 1", "Joystick 2")] == 2 and corrections[("Body 1", "Body 2")] == 1


def _row(mode: str, trial: str, time_s: float) -> TargetRow:
    nan3 = np.full(3, np.nan)
    return TargetRow("P1", trial, mode, 0, time_s, np.full(6, 0.01), nan3, nan3, None, None)


def test_every_mode_present_is_compared_with_every_other_and_the_papers_three_as_before() -> None:
    assert mode_pairs(["dual", "body", "joystick", "body"]) == list(MODE_PAIRS)
    pairs = mode_pairs(list(reversed(MODES)))
    assert len(pairs) == 10 and set(MODE_PAIRS) <= set(pairs) and ("dual", "bubble") in pairs
    rng = np.random.default_rng(4)
    rows = [_row(m, f"{m.capitalize()} 1", float(t)) for m in MODES for t in rng.uniform(4, 8, 12)]
    tests = paper_tests(rows, [])
    times = [t for t in tests if t.family == "modes" and t.quantity == "completion_time_s"]
    compared = [t for t in times if t.test == "mann-whitney-u"]
    assert len(compared) == 10 and {t.correction for t in compared} == {4}  # each mode in four pairs
    assert {t.family for t in tests}.isdisjoint({MISSED_FAMILY, REACHED_FAMILY})  # nothing missed
    _, final = trial_pairs(["Joystick 1", "Mixed 1", "Bubble 1", "Joystick 2", "Body 1"])
    assert final == [("Body 1", "Joystick 2"), ("Mixed 1", "Joystick 2"), ("Bubble 1", "Joystick 2")]
    assert extended(rows, []) and not extended([r for r in rows if r.mode in PAPER_MODES], [])
    assert beyond_the_paper([r for r in rows if r.mode in PAPER_MODES], tests, []) == []


def test_missed_targets_are_tested_by_fisher_and_ranked_slowest() -> None:
    counts = [
        TrialCount("P1", "Dual 1", "dual", 18, (20.0, 20.0)),
        TrialCount("P2", "Dual 1", "dual", 20, ()),
        TrialCount("P1", "Body 1", "body", 5, (20.0,) * 15),
        TrialCount("P1", "Mixed 1", "mixed", 19, (20.0,)),
    ]
    results = {(t.sample_a, t.sample_b): t for t in reached_tests(counts)}
    body_dual = results[("body", "dual")]
    expected = stats.fisher_exact([[5, 15], [38, 2]], alternative="two-sided")
    assert body_dual.p == expected.pvalue and body_dual.statistic == expected.statistic
    assert body_dual.correction == 2 and body_dual.p_corrected == min(1.0, 2 * body_dual.p)
    assert body_dual.mark == "**" and (body_dual.n_a, body_dual.n_b) == (20, 40)
    rows = [_row("dual", "Dual 1", 6.0 + 0.1 * k) for k in range(38)] + [
        _row("body", "Body 1", 5.0 + 0.1 * k) for k in range(5)
    ]
    tests = paper_tests(rows, [], counts)
    reached_only = next(t for t in tests if t.family == "modes" and t.test == "mann-whitney-u")
    with_missed = next(t for t in tests if t.family == MISSED_FAMILY and t.test == "mann-whitney-u")
    assert (reached_only.n_a, reached_only.n_b) == (5, 38)  # body faster on what it reached...
    assert (with_missed.n_a, with_missed.n_b) == (20, 40)  # ... slower with its misses at 20 s
    assert with_missed.statistic > 0.5 * 20 * 40 > reached_only.statistic * 20 * 40 / (5 * 38)
    report = "\n".join(beyond_the_paper(rows, tests, counts))
    assert "| Body | 1 | 5/20 (25 %) |" in report and "| Dual | 2 | 38/40 (95 %) |" in report
    assert "**modes, targets reached**, fisher-exact, reached: body - dual (x2)" in report
    mixed = [_row("mixed", "Mixed 1", 5.5) for _ in range(19)]
    report = "\n".join(beyond_the_paper(rows + mixed, paper_tests(rows + mixed, [], counts), counts))
    assert "| Mixed against Dual | 19/20 against 38/40, p = 1 | 5.50 against 7.85, p = " in report
    assert "| Mixed against Body | 19/20 against 5/20, p = " in report and "Bubble against" not in report


def test_the_campaign_profiles_and_schedules_by_name() -> None:
    assert schedule_modes("extended") == MODES and schedule_modes("paper")[:3] == PAPER_MODES
    assert schedule_modes("mixed, bubble,mixed") == ("mixed", "bubble", "mixed")
    with pytest.raises(ProfileError, match="'fly' is not a mode"):
        schedule_modes("body,fly")
    with pytest.raises(ProfileError, match="not one of default, limited"):
        mobility_overrides("wheelchair")
    limited = mobility_overrides("limited")
    assert limited["simulated_operator"]["body_step_range_m"] == 0.02
    assert limited["session"]["target_time_limit_s"] > 0 and MOBILITY_PROFILES["default"] == {}


def test_simulated_participants_differ_and_are_their_own_seeds() -> None:
    population = draw_population(3, campaign_seed=7)
    assert [p.participant for p in population] == ["SIM01", "SIM02", "SIM03"]
    assert draw_participant(7, 2) == population[1]  # the same whatever the campaign's size
    assert population[0].parameters != population[1].parameters
    assert len({p.seed for p in population}) == 3
    for p in population:
        for name, (low, high) in PARAMETER_RANGES.items():
            assert low <= p.parameters[name] <= high
        overrides = p.config_overrides()["simulated_operator"]
        low_s, high_s = overrides["reaction_time_s"]
        assert low_s <= high_s
    answers = simulated_answers(population[0], 7)
    assert [a.mode for a in answers] == ["joystick", "body", "dual"]
    assert all(a.simulated and all(-3 <= v <= 3 for v in a.answers) for a in answers)


def test_traits_by_hand_and_the_defaults_change_nothing() -> None:
    traits = ParticipantTraits(dual_body_share=0.6, learning_per_trial=0.2)
    assert traits.reaction_scale(3) == pytest.approx(0.64)
    assert traits.body_gain_scale(2) == pytest.approx(1.2)
    assert traits.body_share(2) == pytest.approx(1 - 0.4 * 0.8)
    assert [DEFAULT_TRAITS.reaction_scale(k) for k in (1, 2, 3)] == [1.0, 1.0, 1.0]
    assert [DEFAULT_TRAITS.body_gain_scale(k) for k in (1, 2, 3)] == [1.0, 1.0, 1.0]
    assert DEFAULT_TRAITS.body_share(2) == 1.0
    assert [trial_rank(n) for n in ("Body 2", "Joystick 3", "Dual", None, "")] == [2, 3, 1, 1, 1]
    with pytest.raises(ValueError, match="dual_body_share"):
        ParticipantTraits(dual_body_share=0.0)
