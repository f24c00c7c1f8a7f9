"""``control.attach``: when the virtual link is attached, and the hands-free gesture that attaches it.

The paper attaches the link once, at the start of a trial. In daily use a person attaches it for a
task and lets go after (the paper's discussion: "a real-case scenario would repeatedly attach and
detach the link for each new task, and a mechanism to attach the virtual link should be used").
Attached, the link drives the arm as its mode says; detached, the arm holds still. Each attach is a
new t0 at the effector (Eq. 2), so attaching never moves the arm by itself.

The commands ``attach`` and ``detach`` (Zenoh, ``bodylink attach``, a button in
``safety.buttons``) work always; the gesture, when ``pointer`` is not ``none``, attaches a detached
link when the wearer's head or gaze rests on the effector for ``dwell_s``.
"""

from __future__ import annotations

import math
from typing import Literal

from pydantic import Field

from common.config_base import StrictModel

Pointer = Literal["none", "head", "gaze"]
"""What the attach gesture points with: nothing (commands and buttons only), the tracked head's
forward axis (``inputs.body`` tracks the head), or the headset's gaze ray (``inputs.gaze``)."""


class AttachConfig(StrictModel):
    """The link's attachment and its gesture."""

    start_attached: bool = Field(
        True,
        description="attached from the arm on, as in the paper; false: the arm holds still until attached",
    )
    detach_on_target: bool = Field(
        False, description="a target reached detaches the link: one attach per task (a trial's targets)"
    )
    pointer: Pointer = Field(
        "none", description="none | head (the body pose's forward +x axis) | gaze (inputs.gaze)"
    )
    dwell_s: float = Field(
        1.0, gt=0.0, le=10.0, description="the pointer rests on the effector this long to attach [s]"
    )
    cone_deg: float = Field(
        6.0,
        gt=0.0,
        le=45.0,
        description="'on the effector': the ray passes within this angle of it, seen from the ray's origin "
        "[deg]",
    )
    radius_m: float = Field(
        0.05,
        ge=0.0,
        le=0.3,
        description="... or within this distance of it (a near effector is a large target) [m]",
    )
    pointer_max_age_s: float = Field(
        0.2, gt=0.0, le=2.0, description="an older gaze ray is not used: the dwell starts again [s]"
    )

    @property
    def cone_rad(self) -> float:
        """``cone_deg`` [rad]."""
        return math.radians(self.cone_deg)
