"""A campaign's named schedules and mobility profiles: config sections written into every participant's
config (so its recordings hold them).

Schedules (``--schedule``): ``paper``, the paper's seven trials (the default); ``extended``, one trial
of each mode, the paper's three and the two beyond it (Joystick 1, Body 1, Dual 1, Mixed 1, Bubble
1); or a comma-separated list of modes (``joystick,mixed,bubble,mixed``), one trial each, in order.

Mobility profiles (``--mobility``), the simulated participant's range of motion:

=========  ==========================================================================================
profile    keys
=========  ==========================================================================================
default    none: the loopback participant's own range (trunk twist 0.8, lean 0.5, side tilt 0.4 rad;
           25 cm of lean or step)
limited    a participant who cannot lean (a wheelchair user, the paper's discussion):
           ``simulated_operator.body_step_range_m`` 0.02 (2 cm of trunk translation),
           ``simulated_operator.posture_limits_rad`` (0.6, 0.1, 0.3) (twist 34 deg, lean 5.7 deg, side
           tilt 17 deg); the bubble's neutral zone fitted inside that range, as a range-of-motion
           calibration would (``control.bubble.zone_m`` 0.01, ``zone_deg`` 3): with the default zone
           (3 cm, 10 deg) a 2 cm, 5.7 deg trunk never leaves it and the bubble is body mode;
           ``session.target_time_limit_s`` :data:`TARGET_TIME_LIMIT_S`: a target this participant
           cannot reach is missed and the session goes on
=========  ==========================================================================================
"""

from __future__ import annotations

from typing import Any

from common.vocabulary import MODES
from daemon.config.session import PAPER_SCHEDULE

TARGET_TIME_LIMIT_S = 20.0
"""The limited profile's target time limit [s]: over three times the paper's median completion time."""
SCHEDULES: dict[str, tuple[str, ...]] = {"paper": PAPER_SCHEDULE, "extended": MODES}
MOBILITY_PROFILES: dict[str, dict[str, Any]] = {
    "default": {},
    "limited": {
        "simulated_operator": {"body_step_range_m": 0.02, "posture_limits_rad": [0.6, 0.1, 0.3]},
        "control": {"bubble": {"zone_m": 0.01, "zone_deg": 3.0}},
        "session": {"target_time_limit_s": TARGET_TIME_LIMIT_S},
    },
}


class ProfileError(ValueError):
    """A schedule or a mobility profile that is not known (the message lists the allowed ones)."""


def schedule_modes(text: str) -> tuple[str, ...]:
    """The trials' modes of a ``--schedule`` value: a named schedule or a comma-separated list.

    Raises:
        ProfileError: an unknown name or mode.
    """
    if text in SCHEDULES:
        return SCHEDULES[text]
    modes = tuple(part.strip() for part in text.split(","))
    unknown = [mode for mode in modes if mode not in MODES]
    if unknown or not modes:
        raise ProfileError(
            f"--schedule {text!r}: {', '.join(map(repr, unknown)) or 'empty'} is not a mode "
            f"(a schedule is {' or '.join(SCHEDULES)}, or modes among {', '.join(MODES)} separated by commas)"
        )
    return modes


def mobility_overrides(name: str) -> dict[str, Any]:
    """The config sections of the mobility profile ``name``.

    Raises:
        ProfileError: an unknown profile.
    """
    if name not in MOBILITY_PROFILES:
        raise ProfileError(f"--mobility {name!r} is not one of {', '.join(MOBILITY_PROFILES)}")
    return MOBILITY_PROFILES[name]
