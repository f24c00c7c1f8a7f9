"""Configuration of the HoloLens 2 head-pose adapter (``inputs.body.kind: hololens``).

Defined here rather than in ``daemon.config.models`` so that module can import it into the body
input union without an import cycle; the style is the same (frozen, unknown keys are errors,
units in key names).
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from common.config_base import StrictModel, TransformConfig


class HoloLensConfig(StrictModel):
    """Head pose from a HoloLens 2 app publishing on ``<prefix>/headset/pose`` over Zenoh.

    Frames: the app publishes the head frame in its world W_AR (either axis convention, named in
    each message); the adapter converts it to the right-handed head frame H (x forward, y left,
    z up) in W_AR, then hands out ``T_W->E_H = headset_world_in_world * T_W_AR->H *
    tracked_frame_in_head``.
    """

    kind: Literal["hololens"] = "hololens"
    headset_world_in_world: TransformConfig = Field(
        default_factory=TransformConfig,
        description="registration: pose of the right-handed headset world W_AR in W (identity: W is W_AR)",
    )
    tracked_frame_in_head: TransformConfig | None = Field(
        default=None,
        description="pose of the tracked frame E_H in the right-handed head frame H (x forward, y left, "
        "z up); null: E_H is the head frame",
    )
    relocalized_report_s: float = Field(
        default=2.0,
        gt=0.0,
        le=60.0,
        description="health() reports 'relocalized' for this long after the headset's world moved [s]",
    )


class HoloLensGazeConfig(StrictModel):
    """Gaze rays from a HoloLens 2 app publishing on ``<prefix>/headset/gaze`` (``protocol.gaze``).

    The ray is in the headset's world W_AR (either axis convention, named in each message); the adapter
    converts it to right-handed axes and registers it into W with ``headset_world_in_world``, the same
    registration as the head pose's (give both the same transform).
    """

    kind: Literal["hololens"] = "hololens"
    headset_world_in_world: TransformConfig = Field(
        default_factory=TransformConfig,
        description="registration: pose of the right-handed headset world W_AR in W (identity: W is W_AR)",
    )


class NoGazeConfig(StrictModel):
    """No gaze input (the default): the attach gesture can point with the head, or not at all."""

    kind: Literal["none"] = "none"
