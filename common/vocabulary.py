"""The daemon's words for what it is doing: control modes and statuses, one spelling each.

They are ``Literal`` string types, so a value is its own wire form (``protocol.state`` carries them as
they are) and a misspelling is a type error. The reasons a tick reports (why it stopped, what limited
it) are strings named where they arise, one word for one idea (``daemon.sense.input_frame``,
``daemon.decide.gate``, ``daemon.limit``).
"""

from __future__ import annotations

from typing import Literal

ControlMode = Literal["joystick", "body", "dual"]
"""How the virtual link is driven (the paper's three modes)."""
MODES: tuple[ControlMode, ...] = ("joystick", "body", "dual")

Status = Literal["disarmed", "armed", "stopping", "fault"]
"""The supervisor's state: only ``armed`` moves the arm; ``stopping`` ramps to zero; ``fault`` is latched."""
STATUSES: tuple[Status, ...] = ("disarmed", "armed", "stopping", "fault")
