"""The base of every configuration model, daemon and adapters alike (imports only pydantic).

Unknown keys are errors, values are frozen once loaded, and NaN or infinity is refused everywhere:
no safety key may silently take a value that compares false with every bound.
"""

from __future__ import annotations

import math

from pydantic import BaseModel, ConfigDict, Field, model_validator


class StrictModel(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class TransformConfig(StrictModel):
    """A fixed rigid transform: the child frame's pose in the parent frame.

    ``p_parent = R(quat_xyzw) @ p_child + position_m``. The quaternion is normalised when used;
    a far-from-unit one is a typo and is rejected.
    """

    position_m: tuple[float, float, float] = Field(
        default=(0.0, 0.0, 0.0), description="origin of the child frame in the parent frame [m]"
    )
    quat_xyzw: tuple[float, float, float, float] = Field(
        default=(0.0, 0.0, 0.0, 1.0),
        description="orientation of the child frame in the parent frame (x, y, z, w)",
    )

    @model_validator(mode="after")
    def _quaternion_is_unit(self) -> TransformConfig:
        check_configured_quaternion(self.quat_xyzw)
        return self


CONFIG_QUAT_NORM_TOLERANCE = 1e-3
"""A configured rotation (a registration, a base pose) is typed by a person: a norm further than this
from 1 is a typo, refused rather than normalised into some other rotation."""


def check_configured_quaternion(quat_xyzw: tuple[float, float, float, float]) -> None:
    """Raise ``ValueError`` for a configured quaternion off unit norm by more than the tolerance."""
    norm = math.sqrt(sum(value * value for value in quat_xyzw))
    if not abs(norm - 1.0) <= CONFIG_QUAT_NORM_TOLERANCE:
        raise ValueError(f"quat_xyzw {list(quat_xyzw)} has norm {norm:.6f}; a rotation quaternion has norm 1")
