"""Configuration of the loopback backend: the fake arm and the simulated participant's inputs.

They live with the adapters (not in ``daemon.config``) so that the fakes and the simulated participant import
no daemon module; the daemon's ``Config`` assembles them like every other adapter's configuration.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, model_validator

from common.config_base import StrictModel


class FakeRobotConfig(StrictModel):
    """The loopback arm: integrates the commanded joint velocities."""

    kind: Literal["fake"] = "fake"
    lag_s: float = Field(0.03, ge=0.0, le=1.0, description="first-order lag of the joint velocity loop [s]")
    latency_s: float = Field(0.01, ge=0.0, le=0.5, description="command transport delay [s]")


class SimulatedBodyConfig(StrictModel):
    """Body pose from the simulated operator (thorax marker)."""

    kind: Literal["simulated"] = "simulated"


class SimulatedJoystickConfig(StrictModel):
    """Joystick deflection from the simulated operator's hand."""

    kind: Literal["simulated"] = "simulated"


PostureLimit = Annotated[float, Field(gt=0.0, le=1.6)]  # one bound of the trunk's posture [rad]


class SimulatedOperatorConfig(StrictModel):
    """The simulated participant of the loopback backend (see apps/participant/operator.py)."""

    seed: int = Field(1, ge=0, description="random seed: same seed, same run")
    thorax_offset_from_effector_m: tuple[float, float, float] = Field(
        (0.94, 0.25, 0.19), description="thorax marker position minus the effector's start position, in W [m]"
    )
    reaction_time_s: tuple[float, float] = Field(
        (0.25, 0.45), description="range of the delay before reacting to a new target [s]"
    )
    visual_delay_s: float = Field(0.1, ge=0.0, le=0.5, description="delay of the visuomotor feedback [s]")
    body_gain_per_s: float = Field(4.0, gt=0.0, le=20.0, description="how briskly the body corrects [1/s]")
    body_angular_speed_limit_rad_s: float = Field(0.8, gt=0.0, le=3.0)
    body_step_speed_limit_m_s: float = Field(0.25, gt=0.0, le=1.0)
    body_step_range_m: float = Field(0.25, gt=0.0, le=0.6, description="how far the thorax may lean/step [m]")
    # With body_step_range_m, the participant's mobility profile (a wheelchair user turns and leans little).
    posture_limits_rad: tuple[PostureLimit, PostureLimit, PostureLimit] = Field(
        (0.8, 0.5, 0.4),
        description="how far the trunk may twist (yaw), lean forward or back (pitch), sideways (roll) [rad]",
    )
    joystick_full_deflection_error_m: float = Field(
        0.05, gt=0.0, le=0.5, description="error at which the hand pushes the joystick fully [m]"
    )
    sway_rad: float = Field(0.003, ge=0.0, le=0.05, description="amplitude of postural sway [rad]")
    sway_m: float = Field(0.002, ge=0.0, le=0.05, description="amplitude of translational sway [m]")
    arm_after_s: float | None = Field(
        0.3,
        ge=0.0,
        le=60.0,
        description="the participant asks to arm this long after start, and again every 0.5 s until "
        "armed once (never after a stop); null: never",
    )
    # The two traits of apps.participant.traits (a campaign draws them per participant; the defaults
    # are the participant of every other run, bit for bit).
    dual_body_share: float = Field(
        1.0,
        gt=0.0,
        le=1.0,
        description="in dual mode, the share of each reach the body aims for before the joystick corrects "
        "the rest (1.0: all of it)",
    )
    learning_per_trial: float = Field(
        0.0,
        ge=0.0,
        lt=1.0,
        description="per repeated trial of a mode, the relative drop of the reaction time and rise of the "
        "body's gain, and the share of joystick use that turns to body use (0.0: none)",
    )

    @model_validator(mode="after")
    def _reaction_range_ordered(self) -> SimulatedOperatorConfig:
        low, high = self.reaction_time_s
        if not 0.0 <= low <= high <= 2.0:
            raise ValueError(f"reaction_time_s {list(self.reaction_time_s)} must be 0 <= low <= high <= 2")
        return self
