"""SpaceMouse buttons as operator commands (``safety.buttons``), through the real SpaceMouse adapter.

The adapter reads report bytes from a stand-in HID device (tests/kit/spacemouse_fakes.py) once per tick,
in step with the daemon's loop on the simulated clock; the buttons reach the pipeline in the joystick
sample and a *new press* (not a held button) becomes the configured command, through the same
command queue as Zenoh and the command line.
"""

from __future__ import annotations

import pytest
from kit.failure_helpers import loopback_config
from test_failure_modes_inputs import SpaceMouseRig

pytestmark = pytest.mark.slow  # simulated loop runs


def _press(rig: SpaceMouseRig, left: bool = False, right: bool = False) -> None:
    from kit.spacemouse_fakes import button_report

    rig.device.send(button_report(left=left, right=right))


def test_left_arms_right_stops_and_a_held_button_acts_once() -> None:
    config = loopback_config("body", task={"enabled": False}, safety={"buttons": {"arm": 0, "stop": 1}})
    mouse = SpaceMouseRig()
    with mouse.start(config) as run:
        run.at(0.2, lambda: _press(mouse, left=True))  # arm, and keep it held
        run.at(0.6, lambda: _press(mouse))  # released
        run.at(1.0, lambda: _press(mouse, right=True))  # stop
        run.at(1.1, lambda: _press(mouse))
        run.at(1.5, lambda: _press(mouse, right=True))  # stop again while disarmed: nothing to stop
        run.run(2.0)

    assert all(s.status == "disarmed" for s in run.between(0.0, 0.2)), "nothing before the press"
    armed = run.first(lambda s: s.status == "armed")
    assert 0.2 <= armed.t <= 0.2 + 0.011, "armed by the press, at the next tick or so"
    # Held from 0.2 s to 0.6 s: one press, one arm (the arm transition is the only one until 1.0 s).
    assert all(s.status == "armed" for s in run.between(armed.t, 1.0))
    stop = run.first(lambda s: s.status != "armed", from_s=armed.t)
    assert 1.0 <= stop.t <= 1.011 and stop.stop_reason == "operator_stop:button"
    assert all(s.status == "disarmed" for s in run.between(1.4, 2.0)), "latched; a stop re-arms nothing"
    transitions = [(t.before, t.after) for t in run.pipeline.supervisor.transitions]
    assert transitions.count(("disarmed", "armed")) == 1


def test_buttons_do_nothing_unless_configured() -> None:
    mouse = SpaceMouseRig()
    with mouse.start(loopback_config("body", task={"enabled": False})) as run:
        run.at(0.2, lambda: _press(mouse, left=True, right=True))
        run.run(0.8)
    assert all(s.status == "disarmed" for s in run.states)


def test_a_stop_button_on_a_joystick_that_cannot_report_blocks_arming_in_every_mode() -> None:
    """With ``safety.buttons.stop`` set, the joystick carries a safety control: in body mode too (where
    it drives nothing) an unhealthy joystick (never spoke, unplugged) is a reason not to arm."""
    from kit.safety_helpers import input_frame, joystick_verdict

    from common.rotations import RigidPose
    from daemon.decide.gate import arm_problems

    silent = joystick_verdict(state="unhealthy", health="never_spoke")
    frame = input_frame(1.0, RigidPose.identity(), joystick=silent)
    for mode in ("body", "joystick", "dual"):
        assert "joystick_never_spoke" in arm_problems(mode, frame, None, stop_button=True), mode
    assert arm_problems("body", frame, None, stop_button=False) == [], "no stop button: body mode needs none"
    healthy = input_frame(1.0, RigidPose.identity())
    assert arm_problems("body", healthy, None, stop_button=True) == []


def test_the_attach_and_detach_buttons_attach_and_detach_the_link() -> None:
    """``safety.buttons.attach`` / ``detach`` (control.attach): the link starts detached, the left button
    attaches it, the right one lets go; each press is one command, through the same queue."""
    config = loopback_config(
        "body",
        task={"enabled": False},
        control={"attach": {"start_attached": False}},
        safety={"buttons": {"attach": 0, "detach": 1}},
    )
    mouse = SpaceMouseRig()
    with mouse.start(config) as run:
        run.arm_at(0.2)
        run.at(0.4, lambda: _press(mouse, left=True))  # attach
        run.at(0.5, lambda: _press(mouse))
        run.at(0.8, lambda: _press(mouse, right=True))  # detach
        run.at(0.9, lambda: _press(mouse))
        run.run(1.2)

    def attached(state: object) -> bool:
        attach = getattr(state, "attach", None)
        return attach is not None and attach.attached

    assert not any(attached(s) for s in run.between(0.0, 0.399))
    first = run.first(attached)
    assert 0.4 <= first.t <= 0.411
    assert all(attached(s) for s in run.between(first.t, 0.8))
    assert not any(attached(s) for s in run.between(0.811, 1.2))
    names = [request.name for _, request in run.requests]
    assert names == ["arm"]  # the buttons went through the pipeline's own presses, not the test's queue
