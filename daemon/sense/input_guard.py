"""Input guards: what every body and joystick sample must pass before the control law may use it.

One guard per input kind, each pure and clock-injected (``update(..., now_s)`` once per control
tick, no clock read, never raising into the loop):

- :class:`BodySampleGuard` (``daemon.sense.body_guard``): finiteness, range, receive stamp and
  quaternion norm checks, normalisation and sign continuity, jump / marker-swap rejection (bounded
  by what a body can do in the time elapsed on the daemon clock, :func:`jump_allowance`),
  re-acquisition after loss, and freshness from the age since receipt.
- :class:`JoystickSampleGuard` (``daemon.sense.joystick_guard``): finiteness and range checks,
  freshness of a non-zero value, the adapter's health, and the rest gate (motion resumes only
  from rest).
"""

from __future__ import annotations

from daemon.sense.body_guard import (
    BODY_DROP_REASONS,
    BodyGuardResult,
    BodySampleGuard,
    BodyState,
    Freshness,
    freshness,
    jump_allowance,
)
from daemon.sense.joystick_guard import (
    JOYSTICK_DROP_REASONS,
    JoystickGuardResult,
    JoystickSampleGuard,
    JoystickState,
)

__all__ = [
    "BODY_DROP_REASONS",
    "JOYSTICK_DROP_REASONS",
    "BodyGuardResult",
    "BodySampleGuard",
    "BodyState",
    "Freshness",
    "JoystickGuardResult",
    "JoystickSampleGuard",
    "JoystickState",
    "freshness",
    "jump_allowance",
]
