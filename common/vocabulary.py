"""The daemon's words for what it is doing: control modes and statuses, one spelling each.

They are ``Literal`` string types, so a value is its own wire form (``protocol.state`` carries them as
they are) and a misspelling is a type error. The reasons a tick reports (why it stopped, what
limited it, why a source is not usable or a message was dropped) are the members of
``common.reasons``, one ``StrEnum`` class per kind and one word for one idea, with the builders of the
composite ones (``joint_limit:4``, ``latched:<reason>``) and ``parse_reason``, which takes any of them
apart.
"""

from __future__ import annotations

from typing import Literal

ControlMode = Literal["joystick", "body", "dual", "mixed", "bubble"]
"""How the virtual link is driven: the paper's three modes; ``mixed`` (each axis of the body frame at t0
from the body or from the joystick, ``control.mixing``); ``bubble`` (the body alone: rigid inside a
neutral zone of posture, past it the excess drives the tip at a rate, ``control.bubble``)."""
MODES: tuple[ControlMode, ...] = ("joystick", "body", "dual", "mixed", "bubble")
PAPER_MODES: tuple[ControlMode, ...] = ("joystick", "body", "dual")

AxisSource = Literal["body", "joystick"]
"""Where one axis of the body frame takes its motion from, in ``mixed`` mode."""

OrientationSource = Literal["held", "joystick", "body"]
"""What turns the effector's desired orientation (``control.orientation.source``): ``held`` (the paper's,
Eq. 2: the orientation of t0), ``joystick`` (the SpaceMouse's rotations, velocity), ``body`` (the body's
rotation since t0, position)."""

Status = Literal["disarmed", "armed", "stopping", "fault"]
"""The supervisor's state: only ``armed`` moves the arm; ``stopping`` ramps to zero; ``fault`` is latched."""
STATUSES: tuple[Status, ...] = ("disarmed", "armed", "stopping", "fault")
