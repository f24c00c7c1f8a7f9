"""One vocabulary of reasons (``common.reasons``): the README names every word, :func:`parse_reason`
takes apart every reason a run emits, and every builder's reason parses back into its parts."""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from kit.failure_helpers import LoopRun, ScriptedBody, ScriptedJoystick, edit_once, loopback_config, setter

from adapters.base import PoseSample
from common.reasons import (
    REASON_CLASSES,
    DropReason,
    Health,
    InputProblem,
    LimitReason,
    LoopReason,
    Reason,
    RobotProblem,
    Source,
    StopProgress,
    StopReason,
    clamped_target,
    health_problem,
    in_fault,
    joint_limit,
    keep_out_face,
    latched,
    parse_reason,
    with_detail,
    workspace_face,
)
from common.rotations import RigidPose
from daemon.control.allowed_space import FACE_NAMES
from daemon.control.robot_model import RobotModel
from protocol.state import StateMessage

README = (Path(__file__).resolve().parents[1] / "README.md").read_text(encoding="utf-8")
MEMBERS = [member for kind in (*REASON_CLASSES, Health) for member in kind]
COMPOSITE = [
    RobotProblem.ROBOT_FAULT, RobotProblem.ROBOT_ERROR, LimitReason.TARGET_WORKSPACE,
    LimitReason.TARGET_KEEP_OUT, LimitReason.JOINT_LIMIT, LimitReason.WORKSPACE, LimitReason.KEEP_OUT,
    LimitReason.DISPLAY_NON_FINITE, StopProgress.LATCHED, StopProgress.FAULT, StopReason.OPERATOR_STOP,
    StopReason.BACKGROUND_TASK_DIED, StopReason.DISPLAY_FAILED, StopReason.TASK_FAILED,
]  # fmt: skip
WHOLE = [member for kind in REASON_CLASSES for member in kind if member not in COMPOSITE]
# Words README.md does not name yet (its tables list the common ones): each goes from this set when the
# README names it, and a new member must be named there or added here.
NOT_YET_IN_README: set[str] = set()  # words the README does not name yet (none: keep it so)


# -- the README and the code name the same words ------------------------------------------------------


def _readme_row_words(key: str, after: str | None = None) -> list[str]:
    """The backticked words of the README table row of ``key`` (from ``after`` on, if given)."""
    first_cell = f"| `{key}` |"
    rows = [line.removeprefix(first_cell) for line in README.splitlines() if line.startswith(first_cell)]
    assert len(rows) == 1, f"README.md has {len(rows)} table rows for `{key}`"
    text = rows[0] if after is None else rows[0].split(after, 1)[1]
    return re.findall(r"`([^`]+)`", text)


README_REASONS = [
    *_readme_row_words("reasons"),
    *_readme_row_words("stop_reason"),
    *_readme_row_words("sources", after="`last_drop_reason`:"),
]


def _sample(word: str) -> str:
    """A README word with its placeholders (``<health>``, ``...``) given a sample detail."""
    return re.sub(r"<[^>]+>", "sample", word).replace("...", "sample")


def test_the_readme_rows_list_reasons() -> None:
    assert len(README_REASONS) > 30  # the three rows were found and read


@pytest.mark.parametrize("word", README_REASONS)
def test_every_reason_the_readme_names_is_recognised(word: str) -> None:
    base, detail = parse_reason(_sample(word))
    assert _sample(word) == (base if detail is None else _built(base, detail))


def _built(base: Reason, detail: str) -> str:
    return health_problem(base, detail) if isinstance(base, Source) else with_detail(base, detail)


def test_every_word_of_the_vocabulary_is_in_the_readme() -> None:
    def named(word: str) -> bool:  # inside backticks, as a whole word (`latched:<reason>` names latched)
        return re.search(rf"`[^`\n]*\b{re.escape(word)}\b[^`\n]*`", README) is not None

    missing = {member.value for member in MEMBERS if not named(member)}
    assert missing <= NOT_YET_IN_README, f"name these in README.md: {sorted(missing - NOT_YET_IN_README)}"
    words = {member.value for member in MEMBERS}
    assert not NOT_YET_IN_README - words, "NOT_YET_IN_README holds a word that is no member"


# -- parse_reason ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("member", WHOLE)
def test_a_whole_word_parses_as_itself(member: Reason) -> None:
    assert parse_reason(member) == (member, None)
    assert parse_reason(str(member)) == (member, None)  # the wire's plain string


@pytest.mark.parametrize(
    "text", ["", "nonsense", "speed_limited:3", "joint_limit", "latched", "body_", "target_x", "Body_stale"]
)
def test_anything_else_is_refused_naming_the_text(text: str) -> None:
    with pytest.raises(ValueError, match=re.escape(repr(text))):
        parse_reason(text)


def test_the_builders_spell_the_wire_words() -> None:
    assert joint_limit(4) == "joint_limit:4"
    assert workspace_face("z_min") == "workspace:z_min"
    assert keep_out_face(0, "x_max") == "keep_out:0:x_max"
    assert clamped_target(workspace_face("z_max")) == "target_workspace:z_max"
    assert latched(InputProblem.BODY_STALE) == "latched:body_stale"
    assert in_fault(LimitReason.COMMAND_NON_FINITE) == "fault:command_non_finite"
    assert health_problem(Source.BODY, Health.OCCLUDED) == "body_occluded"
    assert with_detail(StopReason.OPERATOR_STOP, "zenoh") == "operator_stop:zenoh"
    assert with_detail(DropReason.WRONG_TYPE, "position") == "wrong_type:position"
    assert type(joint_limit(4)) is str


DETAIL = st.text(st.characters(min_codepoint=0x20, max_codepoint=0x7E), max_size=40)
HEALTH = st.text(st.characters(min_codepoint=0x21, max_codepoint=0x7E), min_size=1, max_size=40)
FACE = st.sampled_from(FACE_NAMES)


@settings(max_examples=300, deadline=None)
@given(st.sampled_from([*COMPOSITE, *DropReason]), DETAIL)
def test_a_base_and_a_detail_parse_back(base: Reason, detail: str) -> None:
    assert parse_reason(with_detail(base, detail)) == (base, detail)


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(list(Source)), HEALTH)
def test_a_health_problem_parses_back(source: Source, health: str) -> None:
    text = health_problem(source, health)
    whole = next((m for kind in REASON_CLASSES for m in kind if m == text), None)
    # One word for one idea: a health that spells a guard's word (a bridge's "stale") is that word.
    assert parse_reason(text) == ((whole, None) if whole is not None else (source, health))


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 99), FACE, st.integers(1, 9))
def test_the_limits_composites_parse_back(box: int, face: str, joint: int) -> None:
    assert parse_reason(joint_limit(joint)) == (LimitReason.JOINT_LIMIT, str(joint))
    assert parse_reason(workspace_face(face)) == (LimitReason.WORKSPACE, face)
    assert parse_reason(keep_out_face(box, face)) == (LimitReason.KEEP_OUT, f"{box}:{face}")
    assert parse_reason(clamped_target(workspace_face(face))) == (LimitReason.TARGET_WORKSPACE, face)
    assert parse_reason(clamped_target(keep_out_face(box, face))) == (
        LimitReason.TARGET_KEEP_OUT,
        f"{box}:{face}",
    )


STOP = st.one_of(
    st.sampled_from(WHOLE), DETAIL.map(lambda origin: with_detail(StopReason.OPERATOR_STOP, origin))
)


@settings(max_examples=200, deadline=None)
@given(STOP)
def test_a_latched_or_faulted_stop_parses_back_to_its_reason(stop_reason: str) -> None:
    assert parse_reason(latched(stop_reason)) == (StopProgress.LATCHED, stop_reason)
    assert parse_reason(in_fault(stop_reason)) == (StopProgress.FAULT, stop_reason)


# -- a run through the failure paths: every reason it reports parses --------------------------------------


def _all_reasons(states: list[StateMessage]) -> list[str]:
    words: list[str] = []
    for state in states:
        words.extend(state.reasons)
        if state.stop_reason is not None:
            words.append(state.stop_reason)
        for source in (state.sources.body, state.sources.joystick):
            if source.last_drop_reason is not None:
                words.append(source.last_drop_reason)
    return words


def _bases(words: list[str]) -> set[Reason]:
    """Every base word of ``words``, and of the stop reason inside ``latched:`` and ``fault:``."""
    bases: set[Reason] = set()
    for word in set(words):
        base, detail = parse_reason(word)
        bases.add(base)
        if base in (StopProgress.LATCHED, StopProgress.FAULT):
            assert detail is not None
            bases.add(parse_reason(detail)[0])
    return bases


def _poison_jacobian_once(run: LoopRun, at_s: float) -> None:
    """The model's first Jacobian after ``at_s`` is NaN: a non-finite command, a fault."""
    model = run.daemon.model
    original = model.effector_pose_and_jacobian
    due: list[bool] = []

    def poisoned(joint_positions_rad: np.ndarray) -> tuple[RigidPose, np.ndarray]:
        pose, jacobian = original(joint_positions_rad)
        if due:
            due.clear()
            jacobian = np.full_like(jacobian, math.nan)
        return pose, jacobian

    model.effector_pose_and_jacobian = poisoned  # type: ignore[method-assign]
    run.at(at_s, lambda: due.append(True))


def _display_failing_once(run: LoopRun, at_s: float) -> None:
    """A display that raises at its first state at or after ``at_s``: a fault and a stop."""
    failed: list[bool] = []

    def display(state: StateMessage) -> None:
        if state.t >= at_s and not failed:
            failed.append(True)
            raise RuntimeError("a display that failed once")

    run.pipeline.displays.append(display)


BAD_SAMPLES: dict[float, Callable[[PoseSample], PoseSample]] = {
    0.6: lambda s: replace(s, position_in_world=np.array([math.nan, 0.0, 1.0])),  # non_finite
    0.65: lambda s: replace(s, quat_xyzw=np.zeros(4)),  # quat_norm
    0.7: lambda s: replace(s, position_in_world=s.position_in_world + 1.0),  # jump
}
"""One bad body sample each, at these daemon times [s], among good ones (dropped: no stop)."""


def _body_mode_run_through_its_failures() -> list[StateMessage]:
    with LoopRun.start(loopback_config("body"), body=ScriptedBody, joystick=ScriptedJoystick) as run:
        body, joystick, pipeline = run.body, run.joystick, run.pipeline
        run.arm_at(0.3)
        for t_s, edit in BAD_SAMPLES.items():
            run.at(t_s, setter(body, "edit", edit_once(edit)))
        run.at(0.8, setter(joystick, "health_reason", Health.UNPLUGGED))
        run.at(0.9, setter(joystick, "health_reason", None))
        run.at(1.0, setter(body, "frozen", True))  # stale, stopped, lost
        run.at(2.2, setter(body, "frozen", False))  # re-acquired
        run.arm_at(2.5)
        run.at(2.8, setter(body, "health_reason", Health.OCCLUDED))
        run.at(2.9, setter(body, "health_reason", None))
        run.arm_at(3.2)
        run.command_at(3.4, "stop")
        run.arm_at(3.6)
        _poison_jacobian_once(run, 3.8)
        run.command_at(4.0, "disarm")  # clears the fault
        run.arm_at(4.2)
        run.at(4.4, lambda: (pipeline.report_stall(0.3), pipeline.report_stall_end(0.3)))
        run.command_at(4.5, "disarm")
        run.arm_at(4.6)
        _display_failing_once(run, 4.8)
        run.command_at(5.0, "disarm")
        run.arm_at(5.2)
        run.command_at(5.4, "disarm")
        run.arm_at(5.6)
        run.run(6.0)  # armed at the end: the run's own stop
        return run.states


def _joystick_run_into_a_wall_and_a_box(model: RobotModel) -> list[StateMessage]:
    start = model.effector_pose_and_jacobian(model.start_joint_positions_rad)[0].position
    x, y, z = start.tolist()
    safety = {
        "workspace_box_in_world": {"min_m": [-0.9, -0.9, 0.05], "max_m": [0.9, 0.9, z + 0.05]},
        "keep_out_boxes_in_world": [{"min_m": [x - 0.2, y + 0.003, 0.0], "max_m": [x + 0.3, 0.6, 1.0]}],
    }
    config = loopback_config("joystick", task={"enabled": False}, safety=safety)
    with LoopRun.start(config, joystick=ScriptedJoystick) as run:
        joystick = run.joystick
        joystick.override = (0.0, 0.0, 0.0)
        run.arm_at(0.05)
        run.at(0.1, setter(joystick, "override", (0.0, 1.0, 1.0)))  # up and to the side, full speed
        run.command_at(0.8, "stop")  # still deflected: it must come back to rest
        run.at(1.0, setter(joystick, "override", (0.0, 0.0, 0.0)))
        run.arm_at(1.1)
        run.at(1.2, setter(joystick, "override", (0.0, 1.0, 1.0)))
        run.run(1.5)
        return run.states


@pytest.mark.slow  # two simulated runs, 7.5 s of daemon time
def test_every_reason_of_a_run_through_the_failure_paths_parses(gen3: RobotModel) -> None:
    words = _all_reasons(_body_mode_run_through_its_failures())
    words += _all_reasons(_joystick_run_into_a_wall_and_a_box(gen3))
    bases = _bases(words)  # parse_reason raises on any word it does not know
    expected = {
        InputProblem.BODY_STALE, InputProblem.BODY_LOST, InputProblem.BODY_ACQUIRING,
        InputProblem.JOYSTICK_NEEDS_REST, Source.BODY, Source.JOYSTICK, StopProgress.STOP_RAMP,
        StopProgress.LATCHED, StopProgress.FAULT, StopReason.OPERATOR_STOP, StopReason.OPERATOR_DISARM,
        StopReason.DISPLAY_FAILED, StopReason.RUN_ENDED, StopProgress.STOP_DEADLINE,
        LimitReason.COMMAND_NON_FINITE, LimitReason.STATE_NON_FINITE, LimitReason.LINK_HOLDING,
        LimitReason.KEEP_OUT, LimitReason.TARGET_WORKSPACE, LimitReason.TARGET_KEEP_OUT,
        LoopReason.LOOP_STALLED, LoopReason.WATCHDOG_EXPIRED, DropReason.NON_FINITE, DropReason.QUAT_NORM,
        DropReason.JUMP,
    }  # fmt: skip
    assert expected <= bases, f"the run never reported {sorted(expected - bases)}"
