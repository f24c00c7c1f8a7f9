"""``bodylink check-joystick``: which way each push moves the desired point, before the first arm.

    bodylink check-joystick [--config PATH] [--timeout S] [--participant-at X Y Z]

It opens the configured joystick (``inputs.joystick``, the daemon's own adapter), asks for three
pushes, right, away and up, and prints for each the direction in W the daemon's own mapping
(:func:`adapters.joystick_mapping.joystick_velocity_in_world` with ``inputs.joystick_mapping``)
gives it, for example::

    push right -> +y (the participant's right)

The participant holds the SpaceMouse in front of them (the paper's set-up), so a right push must
move the point to their right, away from them toward the arm, up up. Where the participant sits is
the centre of the first keep-out box (``safety.keep_out_boxes_in_world``: their trunk), or
``--participant-at``; they face the arm's effector at its start pose, horizontally. Without either
there is nothing to judge the directions against: the check refuses to start (exit status 2). Exit
status 0 when every push was seen and each moves the point the participant's own way, 1 otherwise,
with the ``axes_in_world`` that would.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from adapters import registry
from adapters.base import AdapterError, JoystickSource
from adapters.joystick_mapping import JoystickMappingConfig, at_rest, joystick_velocity_in_world
from common.rotations import Vec3
from daemon.config.models import Config

DEFAULT_TIMEOUT_S = 20.0
HOLD_S = 0.3
"""A push counts once held this long with one axis beyond :data:`PUSH_DEFLECTION`."""
PUSH_DEFLECTION = 0.3
POLL_S = 0.005

# (what to ask, the device axis it moves in HID_Z_UP, what the participant's own way is called)
PUSHES = (
    ("right", 0, "right"),
    ("away from you", 1, "away"),
    ("up (pull the cap)", 2, "up"),
)
_AXES = "xyz"
EXIT_OK = 0
EXIT_FAILED = 1
EXIT_CANNOT_JUDGE = 2


@dataclass(frozen=True)
class Participant:
    """Where the participant sits and which way they face, in W (z up).

    Attributes:
        position_in_world: their trunk [m].
        facing_in_world: unit, horizontal, from them toward the arm.
    """

    position_in_world: Vec3
    facing_in_world: Vec3

    @property
    def right_in_world(self) -> Vec3:
        return np.cross(self.facing_in_world, np.array([0.0, 0.0, 1.0]))

    def way(self, direction_in_world: Vec3) -> str:
        """The participant's word for a direction: right, left, away, toward, up or down."""
        up = np.array([0.0, 0.0, 1.0])
        scores = {
            "away": float(direction_in_world @ self.facing_in_world),
            "right": float(direction_in_world @ self.right_in_world),
            "up": float(direction_in_world @ up),
        }
        name, score = max(scores.items(), key=lambda item: abs(item[1]))
        return name if score > 0 else {"away": "toward", "right": "left", "up": "down"}[name]

    def world_axis(self, way: str) -> str:
        """The signed W axis closest to the participant's ``right``, ``away`` or ``up``."""
        vector = {
            "right": self.right_in_world,
            "away": self.facing_in_world,
            "up": np.array([0.0, 0.0, 1.0]),
        }[way]
        return signed_axis(vector)


WAY_TEXT = {
    "right": "the participant's right",
    "left": "the participant's left",
    "away": "away from the participant, toward the arm",
    "toward": "toward the participant",
    "up": "up",
    "down": "down",
}


def signed_axis(vector: Vec3) -> str:
    """The signed W axis along the largest component of ``vector``: ``+x`` ... ``-z``."""
    index = int(np.argmax(np.abs(vector)))
    return f"{'+' if vector[index] >= 0 else '-'}{_AXES[index]}"


def participant_from_config(config: Config, at: Vec3 | None = None) -> Participant | None:
    """The participant at ``at`` or at the first keep-out box's centre, facing the effector's start."""
    if at is None:
        boxes = config.safety.keep_out_boxes_in_world
        if not boxes:
            return None
        at = (np.array(boxes[0].min_m) + np.array(boxes[0].max_m)) / 2.0
    from daemon.control.robot_model import RobotModel
    from daemon.runtime import robot_description

    model = RobotModel.from_config(config.robot)
    effector = model.effector_pose(robot_description(config, model).start_joint_positions_rad).position
    facing = np.asarray(effector, dtype=np.float64) - np.asarray(at, dtype=np.float64)
    facing[2] = 0.0
    norm = float(np.linalg.norm(facing))
    if norm < 1e-6:
        return None
    return Participant(np.asarray(at, dtype=np.float64), facing / norm)


@dataclass(frozen=True)
class Push:
    """One push as seen: the dominant device axis of the deflection held (``+x`` ...), and the
    participant's word for where it moves the point (``right`` ...)."""

    device_axis: str
    way: str


def _dominant(deflection: Vec3) -> int:
    return int(np.argmax(np.abs(deflection)))


def check_joystick(
    source: JoystickSource,
    mapping: JoystickMappingConfig,
    participant: Participant,
    *,
    now_s: Callable[[], float],
    sleep: Callable[[float], object],
    say: Callable[[str], object],
    timeout_s: float = DEFAULT_TIMEOUT_S,
) -> list[Push] | None:
    """Ask for each push of :data:`PUSHES` and report it; None when one was not seen in ``timeout_s``."""
    pushes: list[Push] = []
    # A push must leave the deadband well behind, or it maps to no velocity at all.
    threshold = max(PUSH_DEFLECTION, min(0.9, mapping.deadband + 0.2))
    for asked, _, _ in PUSHES:
        say(f"push the cap {asked} and hold it")
        deflection = _wait_for_push(source, now_s, sleep, say, timeout_s, threshold)
        if deflection is None:
            say(f"no push seen within {timeout_s:g} s (health: {source.health(now_s()) or 'ok'})")
            return None
        velocity = joystick_velocity_in_world(deflection, mapping)
        speed = float(np.linalg.norm(velocity))
        if not speed > 0.0:
            say(f"push {asked} maps to no velocity (inside the deadband {mapping.deadband:g}?)")
            return None
        push = Push(signed_axis(deflection), participant.way(velocity / speed))
        pushes.append(push)
        say(
            f"push {asked.split(' (')[0]} -> {signed_axis(velocity)} ({WAY_TEXT[push.way]})"
            f"   [device {push.device_axis}]"
        )
        say("let go")
        if not _wait_for_rest(source, mapping.deadband, now_s, sleep, timeout_s):
            say(f"the cap did not come back to rest within {timeout_s:g} s")
            return None
    return pushes


def _wait_for_push(
    source: JoystickSource,
    now_s: Callable[[], float],
    sleep: Callable[[float], object],
    say: Callable[[str], object],
    timeout_s: float,
    threshold: float,
) -> Vec3 | None:
    start_s = now_s()
    held_since_s: float | None = None
    held_axis = -1
    last_health: str | None = None
    while now_s() - start_s <= timeout_s:
        health = source.health(now_s())
        if health != last_health and health is not None:
            say(f"  joystick: {health}")
        last_health = health
        sample = source.latest(now_s())
        deflection = None if sample is None else np.asarray(sample.deflection, dtype=np.float64)
        if deflection is not None and float(np.max(np.abs(deflection))) >= threshold:
            axis = _dominant(deflection)
            if axis != held_axis or held_since_s is None:
                held_since_s, held_axis = now_s(), axis
            elif now_s() - held_since_s >= HOLD_S:
                return deflection
        else:
            held_since_s = None
        sleep(POLL_S)
    return None


def _wait_for_rest(
    source: JoystickSource,
    deadband: float,
    now_s: Callable[[], float],
    sleep: Callable[[float], object],
    timeout_s: float,
) -> bool:
    start_s = now_s()
    while now_s() - start_s <= timeout_s:
        sample = source.latest(now_s())
        if sample is None or at_rest(np.asarray(sample.deflection, dtype=np.float64), deadband):
            return True
        sleep(POLL_S)
    return False


def verdict(pushes: list[Push], participant: Participant, say: Callable[[str], object]) -> int:
    """Say whether each push moves the point the participant's own way; the exit status."""
    failed = False
    for push, (asked, axis, expected) in zip(pushes, PUSHES, strict=True):
        name = asked.split(" (")[0]
        wanted = f"+{_AXES[axis]}"
        if push.device_axis != wanted:
            failed = True
            say(f"push {name} was read as device {push.device_axis}, not {wanted}: is the device turned?")
        elif push.way != expected:
            failed = True
            say(f"WRONG: push {name} moves the point {WAY_TEXT[push.way]}")
    if not failed:
        say("the mapping matches the participant's own directions")
        return EXIT_OK
    suggestion = ", ".join(f'"{participant.world_axis(way)}"' for _, _, way in PUSHES)
    say(f"for a participant facing {signed_axis(participant.facing_in_world)}: "
        f"inputs.joystick_mapping.axes_in_world: [{suggestion}]")  # fmt: skip
    return EXIT_FAILED


def add_parser(subparsers: Any) -> None:
    """Add ``check-joystick`` to ``bodylink``'s ``add_subparsers()`` object."""
    parser: argparse.ArgumentParser = subparsers.add_parser(
        "check-joystick", help="print where each push of the configured joystick moves the desired point"
    )
    parser.add_argument("--config", help="the daemon's YAML config (inputs.joystick, joystick_mapping)")
    parser.add_argument(
        "--timeout",
        type=float,
        default=DEFAULT_TIMEOUT_S,
        help=f"seconds to wait for each push (default: {DEFAULT_TIMEOUT_S:g})",
    )
    parser.add_argument(
        "--participant-at",
        type=float,
        nargs=3,
        metavar=("X", "Y", "Z"),
        help="where the participant sits in W [m] (default: the first keep-out box's centre)",
    )


def run(config: Config, args: argparse.Namespace) -> int:
    """``bodylink check-joystick``: open the configured joystick, check the three pushes."""
    if not args.timeout > 0.0:
        print("bodylink: --timeout must be > 0")
        return EXIT_FAILED
    at = None if args.participant_at is None else np.array(args.participant_at, dtype=np.float64)
    participant = participant_from_config(config, at)
    if participant is None:
        print(
            "bodylink: check-joystick needs where the participant sits: --participant-at X Y Z, or a"
            " keep-out box around them (safety.keep_out_boxes_in_world)"
        )
        return EXIT_CANNOT_JUDGE
    session: list[Any] = []

    def zenoh_session() -> Any:
        if not session:
            from daemon.report.zenoh_session import open_session

            session.append(open_session(config.zenoh))
        return session[0]

    context = registry.AdapterContext(
        now_s=time.monotonic,
        key_prefix=config.zenoh.prefix,
        zenoh_session=zenoh_session if config.zenoh.enabled else None,
        config=config,
        observe_state=lambda _callback: None,
    )
    try:
        source = registry.create("joystick", config.inputs.joystick, context)
        source.open()
    except (AdapterError, OSError) as error:
        print(f"bodylink: cannot open the joystick ({config.inputs.joystick.kind}): {error}")
        return EXIT_FAILED
    try:
        names = getattr(source, "button_names", ())
        described = getattr(source, "device_description", "") or config.inputs.joystick.kind
        print(f"joystick: {described}" + (f"; buttons: {_buttons(names)}" if names else ""))
        pushes = check_joystick(
            source,
            config.inputs.joystick_mapping,
            participant,
            now_s=time.monotonic,
            sleep=time.sleep,
            say=print,
            timeout_s=args.timeout,
        )
    finally:
        source.close()
        for opened in session:
            opened.close()
    return EXIT_FAILED if pushes is None else verdict(pushes, participant, print)


def _buttons(names: tuple[str | None, ...]) -> str:
    return ", ".join(f"{index} {name}" for index, name in enumerate(names) if name is not None)
