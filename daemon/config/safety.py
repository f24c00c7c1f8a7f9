"""Safety configuration: age limits, output limits, watchdogs, workspace and keep-out boxes, buttons.

Every key has explicit bounds and units in its name; thresholds that must be ordered are checked
together (a ``decelerate`` age above its ``zero`` age, a normal speed above its hard cap, a box
with no volume are all refused at start, naming the key and the value).
"""

from __future__ import annotations

from pydantic import Field, model_validator

from common.config_base import StrictModel
from common.rotations import QUAT_NORM_LIMIT

Vector3 = tuple[float, float, float]


class AgeLimits(StrictModel):
    """How old a source's newest sample may be, measured from receipt on the daemon clock [s].

    Attributes:
        decelerate_s: older than this, a controlled stop starts (the command ramps down).
        zero_s: older than this, the command is exactly zero and the stop is latched.
        lost_s: older than this, the source is lost: re-acquiring it needs a run of valid frames.
    """

    decelerate_s: float = Field(0.05, gt=0.0, le=2.0)
    zero_s: float = Field(0.1, gt=0.0, le=2.0)
    lost_s: float = Field(1.0, gt=0.0, le=10.0)

    @model_validator(mode="after")
    def _ordered(self) -> AgeLimits:
        if not self.decelerate_s < self.zero_s < self.lost_s:
            raise ValueError(
                f"decelerate_s {self.decelerate_s} < zero_s {self.zero_s} < lost_s {self.lost_s} must hold"
            )
        return self


class BoxConfig(StrictModel):
    """An axis-aligned box in the world frame W [m]."""

    min_m: Vector3
    max_m: Vector3

    @model_validator(mode="after")
    def _has_volume(self) -> BoxConfig:
        if not all(low < high for low, high in zip(self.min_m, self.max_m, strict=True)):
            raise ValueError(
                f"min_m {list(self.min_m)} must be below max_m {list(self.max_m)} on every axis "
                "(an empty box is refused)"
            )
        return self


class ButtonsConfig(StrictModel):
    """Joystick buttons (device order, 0 first) that act as operator commands; null: none."""

    arm: int | None = Field(None, ge=0, le=31, description="press to arm")
    disarm: int | None = Field(None, ge=0, le=31, description="press to disarm (controlled stop)")
    stop: int | None = Field(None, ge=0, le=31, description="press to stop (controlled stop, latched)")
    reattach: int | None = Field(None, ge=0, le=31, description="press to re-attach the link")
    attach: int | None = Field(None, ge=0, le=31, description="press to attach the link (control.attach)")
    detach: int | None = Field(None, ge=0, le=31, description="press to detach the link: the arm holds still")

    @model_validator(mode="after")
    def _distinct(self) -> ButtonsConfig:
        buttons = (self.arm, self.disarm, self.stop, self.reattach, self.attach, self.detach)
        used = [b for b in buttons if b is not None]
        if len(used) != len(set(used)):
            raise ValueError(f"each button may have one command; {used} repeats one")
        return self


class SafetyConfig(StrictModel):
    """The safety layer (daemon.sense, daemon.decide, daemon.limit); defaults follow the safety catalogue."""

    joint_acceleration_limit_rad_s2: float = Field(
        1.0, gt=0.0, le=10.0, description="largest change of any joint speed command while armed [rad/s^2]"
    )
    stop_deceleration_rad_s2: float = Field(
        2.0, gt=0.0, le=20.0, description="deceleration of a controlled stop [rad/s^2]"
    )
    cartesian_speed_hard_cap_m_s: float = Field(
        0.25, gt=0.0, le=0.5, description="control.cartesian_speed_limit_m_s may never exceed this [m/s]"
    )
    singularity_scale_from: float = Field(
        17.0, gt=1.0, le=1000.0, description="Jacobian condition number where speed scaling starts"
    )
    singularity_halt_at: float = Field(
        30.0, gt=1.0, le=1000.0, description="... and where motion toward the singularity halts"
    )
    singularity_leaving_multiplier: float = Field(
        2.0, ge=1.0, le=10.0, description="both thresholds are this much wider when moving away"
    )
    workspace_box_in_world: BoxConfig = Field(
        default_factory=lambda: BoxConfig(min_m=(-0.9, -0.9, 0.05), max_m=(0.9, 0.9, 1.2)),
        description="the effector and the desired point stay inside this box [m]",
    )
    keep_out_boxes_in_world: tuple[BoxConfig, ...] = Field(
        (), description="boxes the effector and the desired point never enter (around the user) [m]"
    )
    robot_feedback_timeout_s: float = Field(
        0.05, gt=0.0, le=1.0, description="older joint feedback is a fault and a stop [s]"
    )
    watchdog_timeout_s: float = Field(
        0.1, gt=0.0, le=2.0, description="no loop tick for this long: the watchdog thread stops the arm [s]"
    )
    stop_call_timeout_s: float = Field(
        0.5, gt=0.0, le=5.0, description="longest wait for a best-effort robot stop after a fault [s]"
    )
    quat_norm_tolerance: float = Field(
        0.01,
        gt=0.0,
        le=QUAT_NORM_LIMIT,
        description="reject a body pose whose quaternion norm is further than this from 1 (every source)",
    )
    jump_position_m: float = Field(
        0.05,
        gt=0.0,
        le=1.0,
        description="a body frame received right after the last one may move this far from the last good "
        "one (marker noise, frames received together); the allowance grows with the time elapsed [m]",
    )
    jump_angle_deg: float = Field(
        30.0, gt=0.0, le=180.0, description="... and turn this far; the allowance grows likewise [deg]"
    )
    # The jump rule (daemon/sense/body_guard.py): a body frame received dt after the previous one may
    # lie min(jump_position_m + max_body_speed_m_s * dt, jump_position_cap_m) from the last good one,
    # and turn min(jump_angle_deg + max_body_turn_rate_deg_s * dt, jump_angle_cap_deg); dt is on the
    # daemon clock, the sender's frame counter widens nothing. Defaults: a seated trunk or a head moves
    # well under 2 m/s, and fast voluntary head turns peak at a few hundred deg/s; the caps are what
    # these rates allow within about the decelerate age (5 cm + 2 m/s x 50 ms, 30 deg + 360 deg/s x
    # 83 ms): after a longer gap the stop has begun anyway, and no gap lets one frame move further.
    max_body_speed_m_s: float = Field(
        2.0,
        gt=0.0,
        le=10.0,
        description="the jump allowance grows at this speed with the time since the last body frame "
        "received, on the daemon clock (a trunk or head moves slower) [m/s]",
    )
    max_body_turn_rate_deg_s: float = Field(
        360.0, gt=0.0, le=3600.0, description="... and the angle allowance at this rate [deg/s]"
    )
    jump_position_cap_m: float = Field(
        0.15,
        gt=0.0,
        le=1.0,
        description="a body frame never moves further than this from the last good one [m]",
    )
    jump_angle_cap_deg: float = Field(
        60.0, gt=0.0, le=180.0, description="... nor turns further than this [deg]"
    )
    reacquire_frames: int = Field(
        10, ge=1, le=1000, description="consecutive consistent frames before a lost body source is used again"
    )
    joystick_limit: float = Field(
        1.5, gt=0.0, le=10.0, description="a deflection beyond this on any axis is dropped [full scale]"
    )
    buttons: ButtonsConfig = Field(default_factory=ButtonsConfig)

    @model_validator(mode="after")
    def _ordered(self) -> SafetyConfig:
        if not self.singularity_scale_from < self.singularity_halt_at:
            raise ValueError(
                f"singularity_scale_from {self.singularity_scale_from} must be below "
                f"singularity_halt_at {self.singularity_halt_at}"
            )
        if not self.jump_position_m <= self.jump_position_cap_m:
            raise ValueError(
                f"jump_position_m {self.jump_position_m} must not exceed jump_position_cap_m "
                f"{self.jump_position_cap_m}"
            )
        if not self.jump_angle_deg <= self.jump_angle_cap_deg:
            raise ValueError(
                f"jump_angle_deg {self.jump_angle_deg} must not exceed jump_angle_cap_deg "
                f"{self.jump_angle_cap_deg}"
            )
        return self
