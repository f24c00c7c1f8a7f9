"""One word for one idea: a source that is not usable is named the same in the tick's reasons, in the
stop it starts and in the cut at its zero deadline."""

from __future__ import annotations

import pytest
from kit.safety_helpers import input_frame, joystick_verdict

from daemon.config.safety import AgeLimits
from daemon.decide.gate import input_cut_reason, input_stop_reason

LIMITS = AgeLimits()


@pytest.mark.parametrize(
    ("state", "health", "age_s", "word"),
    [
        ("decelerate", None, LIMITS.decelerate_s * 1.01, "joystick_stale"),
        ("zero", None, LIMITS.zero_s * 1.5, "joystick_stale"),
        ("lost", None, LIMITS.lost_s * 2.0, "joystick_lost"),
        ("unhealthy", "unplugged", LIMITS.lost_s * 2.0, "joystick_unplugged"),
    ],
)
def test_the_joystick_is_named_alike_in_the_reasons_the_stop_and_the_cut(
    state: str, health: str | None, age_s: float, word: str
) -> None:
    joystick = joystick_verdict((0.5, 0.0, 0.0), state, health=health, age_s=age_s)  # type: ignore[arg-type]
    frame = input_frame(1.0, None, joystick=joystick)
    assert frame.joystick_problem == word
    assert word in frame.reasons
    assert input_stop_reason("joystick", frame) == word
    if age_s > LIMITS.zero_s:
        assert input_cut_reason("joystick", frame, LIMITS, LIMITS) == word


def test_a_usable_joystick_has_no_problem_and_stops_nothing() -> None:
    frame = input_frame(1.0, None, joystick=joystick_verdict((0.5, 0.0, 0.0), "fresh", age_s=0.001))
    assert frame.joystick_problem is None
    assert input_stop_reason("joystick", frame) is None
    assert input_cut_reason("joystick", frame, LIMITS, LIMITS) is None
