"""apps.analysis.statistics: the paper's tests, corrections and marks; apps.campaign's participants."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from apps.analysis.statistics import compare, normality, significance_mark, trial_pairs
from apps.campaign.answers import simulated_answers
from apps.campaign.population import PARAMETER_RANGES, draw_participant, draw_population
from apps.participant.traits import DEFAULT_TRAITS, ParticipantTraits, trial_rank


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
