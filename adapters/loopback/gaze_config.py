"""Configuration of the simulated participant's gaze (``inputs.gaze.kind: simulated``).

Beside the loopback backend's other configurations, for the same reason: the simulated participant
imports no daemon module.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from common.config_base import StrictModel


class SimulatedGazeConfig(StrictModel):
    """Where the simulated participant looks: at the effector to attach a detached link, else at the
    target (``apps/participant/gaze.py``)."""

    kind: Literal["simulated"] = "simulated"
    reaction_s: float = Field(
        0.3, ge=0.0, le=3.0, description="from seeing the link detached to looking at the effector [s]"
    )
    scatter_deg: float = Field(
        1.0, ge=0.0, le=10.0, description="the fixation's scatter about where it aims (one sigma) [deg]"
    )
    eyes_above_body_m: float = Field(
        0.4, ge=0.0, le=1.0, description="the eyes above the tracked body frame's origin (a thorax) [m]"
    )
    seed: int = Field(1, ge=0, description="random seed of the scatter: same seed, same run")
