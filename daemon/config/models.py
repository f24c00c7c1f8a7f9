"""Configuration models. Units are in the key names; every safety-relevant key has explicit bounds.

The defaults *are* the loopback configuration: ``config.yaml`` at the top of the repository spells
them out, and a test keeps the two equal. Unknown keys are errors (``extra="forbid"``), so a typo
never silently falls back to a default.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal

from pydantic import Field, field_validator, model_validator

from adapters.bridge.config import ZenohBodyInputConfig, ZenohJoystickInputConfig
from adapters.hololens.config import HoloLensConfig, HoloLensGazeConfig, NoGazeConfig
from adapters.joystick_mapping import JoystickMappingConfig
from adapters.kinova.config import KortexRobotConfig
from adapters.loopback.config import (
    FakeRobotConfig,
    SimulatedBodyConfig,
    SimulatedJoystickConfig,
    SimulatedOperatorConfig,
)
from adapters.loopback.gaze_config import SimulatedGazeConfig
from adapters.natnet.config import NatNetConfig
from adapters.spacemouse.config import SpaceMouseConfig
from common.config_base import StrictModel, TransformConfig

# Adapter config models import only pydantic: choosing an adapter by name imports no vendor library.
from common.vocabulary import AxisSource, ControlMode, OrientationSource
from daemon.config.attach import AttachConfig
from daemon.config.calibration import CALIBRATED_KEYS, AppliedCalibration
from daemon.config.range_file import AppliedRangeFit
from daemon.config.record import RecordConfig
from daemon.config.safety import AgeLimits, SafetyConfig, Vector3
from daemon.config.session import BUTTON_LIMIT, SessionConfig
from daemon.config.zenoh_security import ZenohSecurityConfig, check_exposure

RobotModelName = Literal["gen3", "jaco2"]


class LoopConfig(StrictModel):
    rate_hz: float = Field(200.0, ge=10.0, le=2000.0, description="control loop rate [Hz]")
    spin_s: float = Field(
        0.0001,
        ge=0.0,
        le=0.005,
        description="the loop wakes on a timerfd this long before each tick and spins the rest [s]",
    )
    max_dt_s: float = Field(
        0.05, gt=0.0, le=0.5, description="longest step the integrators accept after a late tick [s]"
    )


class ArmPointConfig(StrictModel):
    """A point of the arm that the QP servo keeps out of the keep-out boxes: a link frame's origin,
    with a sphere of ``radius_m`` around it (the boxes are grown by it)."""

    frame: str = Field(min_length=1, description="a link frame of the robot model (its URDF link name)")
    radius_m: float = Field(ge=0.0, le=0.5, description="radius of the sphere kept out around the point [m]")


# The effector, the wrist and the elbow of each model, with radii that cover the links around them:
# what ``control.qp.arm_points: null`` means. The frames are links of daemon/control/models/*.urdf.
DEFAULT_ARM_POINTS: dict[str, tuple[ArmPointConfig, ...]] = {
    "gen3": (
        ArmPointConfig(frame="end_effector_link", radius_m=0.05),
        ArmPointConfig(frame="spherical_wrist_2_link", radius_m=0.06),
        ArmPointConfig(frame="forearm_link", radius_m=0.07),
    ),
    "jaco2": (
        ArmPointConfig(frame="end_effector", radius_m=0.05),
        ArmPointConfig(frame="j2s6s200_link_5", radius_m=0.06),
        ArmPointConfig(frame="j2s6s200_link_3", radius_m=0.07),
    ),
}


class BodyBoxConfig(StrictModel):
    """An axis-aligned keep-out box in the tracked body's frame E_H [m]: it moves with the person."""

    min_m: Vector3 = Field(description="lowest corner in E_H [m]")
    max_m: Vector3 = Field(description="highest corner in E_H [m]")

    @model_validator(mode="after")
    def _has_volume(self) -> BodyBoxConfig:
        flat = [
            f"{axis}: min_m {low} >= max_m {high}"
            for axis, low, high in zip("xyz", self.min_m, self.max_m, strict=True)
            if not low < high
        ]
        if flat:
            raise ValueError(
                f"a body box needs min_m below max_m on every axis of E_H ({'; '.join(flat)}): "
                "an empty box is refused"
            )
        return self


class QpConfig(StrictModel):
    """The QP servo (``control.solver: qp``): its posture task, the arm points kept out of the
    keep-out boxes, and the solver's caps."""

    posture_weight: float = Field(
        0.001, ge=0.0, le=1.0, description="weight of the pull toward the model's start posture (redundancy)"
    )
    arm_points: tuple[ArmPointConfig, ...] | None = Field(
        None,
        description="points kept out of the keep-out boxes; null: the model's effector, wrist and elbow",
    )
    activation_distance_m: float = Field(
        0.1, gt=0.0, le=1.0, description="a point this close to a grown box gets its constraint [m]"
    )
    gamma: float = Field(
        0.02, gt=0.0, le=1.0, description="share of the distance to a box face a point may close per tick"
    )
    body_boxes: tuple[BodyBoxConfig, ...] = Field(
        (),
        description="keep-out boxes attached to the tracked body (in E_H, moving with it) for the arm points",
    )
    max_iterations: int = Field(100, ge=1, le=10000, description="solver iteration cap per tick")
    # The iteration caps bound a solve's time; this catches what they do not (a stalled machine).
    # ProxQP has no clock: the cap is checked once the solve returns, so it cannot interrupt one. One
    # 200 Hz period: a command computed from inputs older than a tick is not sent.
    time_limit_s: float = Field(
        0.005, gt=0.0, le=0.05, description="a solve that takes longer is a failure and a stop [s]"
    )


class MixingConfig(StrictModel):
    """``mixed`` mode: which input moves the desired point along each axis of the body frame at t0
    (X forward, Y to the left, Z up: the body-frame convention the README states in "What is computed")."""

    axes_from: tuple[AxisSource, AxisSource, AxisSource] = Field(
        ("joystick", "body", "body"),
        description="body | joystick for the body frame's X (depth), Y (lateral) and Z (vertical) at t0",
    )

    @property
    def from_body(self) -> tuple[bool, bool, bool]:
        """Per axis (X, Y, Z), True where the body moves the point: the daemon's and the participant's."""
        x, y, z = (source == "body" for source in self.axes_from)
        return x, y, z


class AmplificationConfig(StrictModel):
    """The body's motion since t0 scaled before the link sees it (body, dual, mixed and bubble mode):
    a small range of motion made to cover the task sphere. ``bodylink range-calibrate`` fits it to a
    participant (``control.range_fit``); 1 and 1 are the paper's modes, bit for bit."""

    rotation_gain: float = Field(
        1.0, ge=0.1, le=10.0, description="the body's rotation since t0 times this swings the link [1]"
    )
    translation_gain: float = Field(
        1.0, ge=0.1, le=20.0, description="the body's translation since t0 times this moves the link [1]"
    )
    pivot_in_body_m: Vector3 = Field(
        (0.0, 0.0, 0.0),
        description="the point the body turns about, in E_H [m]: the link swings about it, its translation "
        "is the one scaled (0: E_H's origin)",
    )


class BubbleConfig(StrictModel):
    """``bubble`` mode: the neutral zone of the body's turn since t0, and the rate past it."""

    zone_deg: float = Field(
        10.0, gt=0.0, le=90.0, description="inside this turn of the body since t0 the link is rigid [deg]"
    )
    zone_m: float = Field(
        0.03,
        gt=0.0,
        le=0.5,
        description="inside this displacement of the body since t0 the link is rigid [m]",
    )
    rate_per_s: float = Field(
        2.0, gt=0.0, le=10.0, description="past the zone: the tip's velocity per metre of its lead [1/s]"
    )

    @property
    def zone_rad(self) -> float:
        """``zone_deg`` [rad]."""
        return math.radians(self.zone_deg)


class OrientationConfig(StrictModel):
    """What turns the effector's desired orientation; ``held`` (the paper's) keeps the orientation of t0."""

    source: OrientationSource = Field(
        "held",
        description="held (the orientation at t0, Eq. 2) | joystick (the SpaceMouse's rotations turn it, "
        "velocity) | body (the body's rotation since t0 turns it, position)",
    )
    joystick_gain_rad_s: float = Field(
        0.6,
        gt=0.0,
        le=1.74,
        description="joystick: angular speed of the desired orientation at full twist [rad/s]",
    )
    body_gain: float = Field(
        1.0,
        ge=0.0,
        le=2.0,
        description="body: fraction of the body's rotation since t0 applied to the effector's orientation "
        "at t0 [1] (1: the effector turns as the body does, 0: held)",
    )
    lead_limit_deg: float = Field(
        30.0,
        gt=0.0,
        le=90.0,
        description="the desired orientation leads the effector's by at most this angle [deg] (no wind-up)",
    )

    @property
    def lead_limit_rad(self) -> float:
        """``lead_limit_deg`` [rad]."""
        return math.radians(self.lead_limit_deg)

    @property
    def rotations_gain_rad_s(self) -> float | None:
        """The joystick's angular speed at full twist where its rotations drive the orientation
        (``source: joystick``) [rad/s]; None elsewhere: then the rotations are not read at all."""
        return self.joystick_gain_rad_s if self.source == "joystick" else None


class ControlConfig(StrictModel):
    mode: ControlMode = Field(
        "dual",
        description="joystick | body | dual (the paper's modes) | mixed (per axis: control.mixing) | "
        "bubble (body alone, rate past a zone: control.bubble)",
    )
    mixing: MixingConfig = Field(default_factory=MixingConfig)
    bubble: BubbleConfig = Field(default_factory=BubbleConfig)
    orientation: OrientationConfig = Field(default_factory=OrientationConfig)
    attach: AttachConfig = Field(default_factory=AttachConfig)
    gain_per_s: float = Field(0.5, gt=0.0, le=5.0, description="resolved-rate gain k [1/s]")
    damping: float = Field(
        0.02, ge=0.0, le=1.0, description="damping of the pseudo-inverse (lambda, in twist units)"
    )
    joint_speed_limit_rad_s: float = Field(
        0.5, gt=0.0, le=1.4, description="cap on every joint speed, below the model's limits [rad/s]"
    )
    cartesian_speed_limit_m_s: float = Field(
        0.15, gt=0.0, le=0.5, description="cap on the effector's linear speed [m/s]"
    )
    angular_speed_limit_rad_s: float = Field(
        0.5, gt=0.0, le=1.74, description="cap on the effector's angular speed [rad/s]"
    )
    joint_limit_margin_rad: float = Field(
        0.1, ge=0.05, le=0.5, description="motion toward a joint limit stops this far from it [rad]"
    )
    solver: Literal["dls", "qp"] = Field(
        "dls", description="dls: damped pseudo-inverse | qp: constrained QP (joint limits, keep-out boxes)"
    )
    qp: QpConfig = Field(default_factory=QpConfig)
    amplification: AmplificationConfig = Field(default_factory=AmplificationConfig)
    range_fit: AppliedRangeFit | None = Field(
        None,
        description="the participant's range-of-motion file behind amplification and the bubble's zone "
        "and rate: given as a path (control.range_fit: FILE), written by the loader with the file's content",
    )

    @model_validator(mode="after")
    def _range_fit_is_the_gains_in_use(self) -> ControlConfig:
        # A recording keeps it as the evidence behind its gains: it must be the fit that set them.
        fit = self.range_fit
        if fit is None:
            return self
        derived = fit.derived
        in_use = (
            ("amplification.rotation_gain", self.amplification.rotation_gain, derived.rotation_gain),
            ("amplification.translation_gain", self.amplification.translation_gain, derived.translation_gain),
            ("amplification.pivot_in_body_m", self.amplification.pivot_in_body_m, derived.pivot_in_body_m),
            ("bubble.zone_deg", self.bubble.zone_deg, derived.bubble_zone_deg),
            ("bubble.zone_m", self.bubble.zone_m, derived.bubble_zone_m),
            ("bubble.rate_per_s", self.bubble.rate_per_s, derived.bubble_rate_per_s),
        )
        for key, value, fitted in in_use:
            if value != fitted:
                raise ValueError(
                    f"control.{key} {value!r} is not the fit's {fitted!r} (control.range_fit, the file "
                    f"{fit.file!r}): give the fit as control.range_fit: FILE"
                )
        return self


RobotAdapterConfig = Annotated[FakeRobotConfig | KortexRobotConfig, Field(discriminator="kind")]


class RobotConfig(StrictModel):
    model: RobotModelName = Field("gen3", description="gen3 (7-DOF, default) | jaco2 (6-DOF)")
    start_joint_positions_deg: tuple[float, ...] | None = Field(
        None, description="initial joint angles of the fake robot [deg], joint_1 first; None: the model's own"
    )
    adapter: RobotAdapterConfig = Field(default_factory=FakeRobotConfig)
    base_pose_in_world: TransformConfig = Field(
        default_factory=TransformConfig,
        description="the robot base's pose in the world frame W; identity: W is the base",
    )


BodyInputConfig = Annotated[
    SimulatedBodyConfig | NatNetConfig | HoloLensConfig | ZenohBodyInputConfig, Field(discriminator="kind")
]
GazeInputConfig = Annotated[
    NoGazeConfig | HoloLensGazeConfig | SimulatedGazeConfig, Field(discriminator="kind")
]
JoystickInputConfig = Annotated[
    SimulatedJoystickConfig | SpaceMouseConfig | ZenohJoystickInputConfig, Field(discriminator="kind")
]


class InputsConfig(StrictModel):
    body: BodyInputConfig = Field(default_factory=SimulatedBodyConfig)
    joystick: JoystickInputConfig = Field(default_factory=SimulatedJoystickConfig)
    joystick_mapping: JoystickMappingConfig = Field(default_factory=JoystickMappingConfig)
    gaze: GazeInputConfig = Field(
        default_factory=NoGazeConfig,
        description="none | hololens | simulated (the loopback participant's eyes): the gaze ray "
        "(control.attach.pointer: gaze)",
    )
    body_age_limits: AgeLimits = Field(
        default_factory=AgeLimits,
        description="body sample ages: a stop starts / the command is zero / the source is lost [s]",
    )
    joystick_age_limits: AgeLimits = Field(
        default_factory=AgeLimits,
        description="the same for a non-zero joystick value (a joystick at rest may be silent) [s]",
    )


class TaskConfig(StrictModel):
    """The paper's positioning task: a center and points on a sphere, one target at a time."""

    enabled: bool = Field(True, description="run the trial of targets")
    sphere_radius_m: float = Field(0.15, gt=0.0, le=0.5)
    sphere_targets: int = Field(15, ge=1, le=200, description="points on the sphere (Fibonacci lattice)")
    tolerance_m: float = Field(
        0.02, gt=0.0, le=0.2, description="reached when the effector is this close [m]"
    )
    dwell_s: float = Field(1.0, ge=0.0, le=10.0, description="... for this long without leaving [s]")


class ZenohConfig(StrictModel):
    enabled: bool = Field(True, description="open a Zenoh session and publish the state")
    prefix: str = Field("bodylink", pattern=r"^[A-Za-z0-9_\-]+(/[A-Za-z0-9_\-]+)*$")
    mode: Literal["peer", "client", "router"] = "peer"
    listen: tuple[str, ...] = Field(("tcp/127.0.0.1:7447",), description="endpoints to listen on")
    connect: tuple[str, ...] = Field((), description="endpoints to connect to")
    multicast_scouting: bool = Field(False, description="off: peers are found through the endpoints only")
    state_rate_hz: float | None = Field(
        None, gt=0.0, le=2000.0, description="publish rate of bodylink/state [Hz]; null: every tick"
    )
    display_rate_hz: float | None = Field(
        30.0,
        gt=0.0,
        le=2000.0,
        description="publish rate of bodylink/state/display, the viewers' copy of the state [Hz]; null: none",
    )
    security: ZenohSecurityConfig = Field(
        default_factory=ZenohSecurityConfig,
        description="who may connect and command: Zenoh authentication, access control, TLS",
    )

    @field_validator("listen", "connect")
    @classmethod
    def _endpoints_have_a_protocol(cls, endpoints: tuple[str, ...]) -> tuple[str, ...]:
        for endpoint in endpoints:
            protocol, sep, address = endpoint.partition("/")
            if (
                not sep
                or protocol not in ("tcp", "udp", "tls", "quic", "unixsock-stream", "ws")
                or not address
            ):
                raise ValueError(f"{endpoint!r} is not a Zenoh endpoint like tcp/127.0.0.1:7447")
        return endpoints

    @model_validator(mode="after")
    def _exposure_is_protected(self) -> ZenohConfig:
        problems = check_exposure(self.listen, self.security, self.connect)
        if problems:
            raise ValueError("; ".join(problems))
        return self


def _same_transform(value: Any, transform: TransformConfig) -> bool:
    """``value`` is ``transform`` to 1e-9 (a section may re-derive its transform's floats)."""
    position_m, quat_xyzw = getattr(value, "position_m", None), getattr(value, "quat_xyzw", None)
    if position_m is None or quat_xyzw is None:
        return False
    position = max(abs(a - b) for a, b in zip(position_m, transform.position_m, strict=True))
    dot = abs(sum(a * b for a, b in zip(quat_xyzw, transform.quat_xyzw, strict=True)))
    return bool(position <= 1e-9 and abs(1.0 - dot) <= 1e-9)  # q and -q are the same rotation


class Config(StrictModel):
    """The whole daemon configuration (the defaults are the loopback backend)."""

    loop: LoopConfig = Field(default_factory=LoopConfig)
    control: ControlConfig = Field(default_factory=ControlConfig)
    robot: RobotConfig = Field(default_factory=RobotConfig)
    inputs: InputsConfig = Field(default_factory=InputsConfig)
    simulated_operator: SimulatedOperatorConfig = Field(default_factory=SimulatedOperatorConfig)
    task: TaskConfig = Field(default_factory=TaskConfig)
    zenoh: ZenohConfig = Field(default_factory=ZenohConfig)
    safety: SafetyConfig = Field(default_factory=SafetyConfig)
    record: RecordConfig = Field(default_factory=RecordConfig)
    session: SessionConfig = Field(default_factory=SessionConfig)
    calibrations: dict[str, AppliedCalibration] = Field(
        default_factory=dict,
        description="the calibration files behind the {calibration: FILE} registrations, by key "
        "(inputs.body.motive_in_world, ...): written by the loader, each with the transform at its key",
    )

    @model_validator(mode="after")
    def _speeds_under_hard_caps(self) -> Config:
        if self.control.cartesian_speed_limit_m_s > self.safety.cartesian_speed_hard_cap_m_s:
            raise ValueError(
                f"control.cartesian_speed_limit_m_s {self.control.cartesian_speed_limit_m_s} must not exceed "
                f"safety.cartesian_speed_hard_cap_m_s {self.safety.cartesian_speed_hard_cap_m_s}"
            )
        return self

    @model_validator(mode="after")
    def _gaze_pointer_has_a_gaze(self) -> Config:
        if self.control.attach.pointer == "gaze" and self.inputs.gaze.kind == "none":
            raise ValueError(
                "control.attach.pointer 'gaze' needs a gaze input: set inputs.gaze.kind (hololens), "
                "or point with the head (pointer: head) or not at all (pointer: none)"
            )
        return self

    @model_validator(mode="after")
    def _session_buttons_free(self) -> Config:
        # Both sections read the same joystick's buttons: one press would issue both commands.
        safety = {
            name: index for name, index in self.safety.buttons.model_dump().items() if index is not None
        }
        session = {
            name: index for name, index in self.session.buttons.model_dump().items() if index is not None
        }
        clashes = [
            f"session.buttons.{name} and safety.buttons.{safety_name} are both button {index}"
            for name, index in session.items()
            for safety_name, safety_index in safety.items()
            if index == safety_index
        ]
        if clashes:
            taken = ", ".join(f"{name} {index}" for name, index in safety.items())
            raise ValueError(
                f"{'; '.join(clashes)}: one press would issue both commands; session.buttons may use "
                f"any button 0-{BUTTON_LIMIT} that safety.buttons leaves free (it uses {taken})"
            )
        return self

    @model_validator(mode="after")
    def _calibrations_are_the_transforms_in_use(self) -> Config:
        # A recording keeps these as the evidence behind its registrations: each must be the one at
        # its key, never a leftover or a hand-written entry beside another transform.
        keys = {".".join(path): name for path, name in CALIBRATED_KEYS}
        for key, applied in self.calibrations.items():
            if key not in keys:
                raise ValueError(f"calibrations: {key!r} is not a calibrated key; allowed: {', '.join(keys)}")
            value: Any = self
            for part in key.split("."):
                value = getattr(value, part, None)
            if not _same_transform(value, applied.transform):
                raise ValueError(
                    f"calibrations.{key}: the file {applied.file!r} holds another transform than the one "
                    f"at {key} ({value}); give the registration as {{calibration: FILE}}"
                )
        return self
