"""The state message as the report stage builds it: the fast construction equals pydantic's own, and a
non-finite number is shown as zero and named, never sent as NaN."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic_core import to_json

from daemon.clock import SimulatedClock
from daemon.config import parse_config
from daemon.report.state_message import _shown, construct
from daemon.runtime import Daemon
from protocol.state import PoseMessage, SourceMessage, SourcesMessage, StateMessage, TargetMessage


def _rebuilt(message: object) -> object:
    """The same message rebuilt field by field with pydantic's model_construct."""
    if isinstance(message, (StateMessage, SourcesMessage, SourceMessage, PoseMessage, TargetMessage)):
        values = {name: _rebuilt(getattr(message, name)) for name in type(message).model_fields}
        return type(message).model_construct(**values)
    return message


@pytest.fixture(scope="module")
def states() -> list[StateMessage]:
    """States of an armed dual-mode trial on the loopback backend (a target, a body pose, reasons)."""
    config = parse_config({"zenoh": {"enabled": False}}, "<test>")
    clock = SimulatedClock()
    seen: list[StateMessage] = []
    with Daemon(config, clock) as daemon:
        for _ in range(400):
            clock.advance(0.005)
            seen.append(daemon.pipeline.step(clock.now()))
    return seen


def test_the_fast_construction_equals_model_construct(states: list[StateMessage]) -> None:
    armed = [state for state in states if state.status == "armed" and state.target is not None]
    assert armed and states[0].status == "disarmed"
    for state in (states[0], armed[0], armed[-1]):
        rebuilt = _rebuilt(state)
        assert rebuilt == state
        assert to_json(rebuilt) == to_json(state)
        assert state.model_fields_set == set(StateMessage.model_fields)
        assert StateMessage.model_validate_json(to_json(state)) == state


def test_construct_makes_every_field_readable() -> None:
    pose = construct(PoseMessage, position=(1.0, 2.0, 3.0), quat_xyzw=(0.0, 0.0, 0.0, 1.0))
    assert pose == PoseMessage(position=(1.0, 2.0, 3.0), quat_xyzw=(0.0, 0.0, 0.0, 1.0))
    assert pose.position == (1.0, 2.0, 3.0)


def test_a_non_finite_number_is_shown_as_zero_and_named() -> None:
    reasons: list[str] = []
    shown = _shown(np.array([1.5, math.nan, -math.inf]), reasons, "joint_positions")
    assert shown == (1.5, 0.0, 0.0)
    assert reasons == ["display_non_finite:joint_positions"]
    assert _shown(np.array([0.25, -2.0]), reasons, "x") == (0.25, -2.0) and len(reasons) == 1


def test_a_state_is_encoded_once_for_all_its_displays(states: list[StateMessage]) -> None:
    from protocol.state import encode_state

    first = encode_state(states[-1])
    assert encode_state(states[-1]) is first  # the same message: the same bytes, not encoded again
    other = encode_state(states[-2])
    assert other is not first and other == states[-2].model_dump_json().encode()
    assert encode_state(states[-1]) == first
