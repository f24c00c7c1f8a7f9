"""Configuration of the NatNet body-pose adapter (``inputs.body.kind: natnet``).

Imports only pydantic (and the standard library), so that ``daemon.config.models`` can put
:class:`NatNetConfig` into its discriminated union without importing the adapter.
"""

from __future__ import annotations

import ipaddress
from typing import Annotated, Literal

from pydantic import Field, field_validator, model_validator

from common.config_base import StrictModel, check_configured_quaternion

FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]


def _ipv4(text: str) -> str:
    try:
        ipaddress.IPv4Address(text)
    except ValueError:
        raise ValueError(f"{text!r} is not an IPv4 address like 192.168.1.10") from None
    return text


class MotiveRegistrationConfig(StrictModel):
    """Pose of Motive's frame, after its Y-up axes are turned Z-up, in the world frame W."""

    position_m: Annotated[
        tuple[FiniteFloat, FiniteFloat, FiniteFloat], Field(description="origin of the Motive frame in W [m]")
    ] = (0.0, 0.0, 0.0)
    quat_xyzw: Annotated[
        tuple[FiniteFloat, FiniteFloat, FiniteFloat, FiniteFloat],
        Field(description="orientation of the Motive frame in W, unit quaternion (x, y, z, w)"),
    ] = (0.0, 0.0, 0.0, 1.0)

    @field_validator("position_m")
    @classmethod
    def _within_a_room(cls, position: tuple[float, float, float]) -> tuple[float, float, float]:
        if any(abs(value) > 100.0 for value in position):
            raise ValueError(f"{list(position)} is more than 100 m from the world origin")
        return position

    @field_validator("quat_xyzw")
    @classmethod
    def _unit_quaternion(cls, quat: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
        check_configured_quaternion(quat)  # a typo fails here, not normalised into another rotation
        return quat


class NatNetConfig(StrictModel):
    """Body pose from OptiTrack Motive over NatNet (one rigid body, e.g. the thorax marker)."""

    kind: Literal["natnet"] = "natnet"
    server_address: str = Field("127.0.0.1", description="IPv4 address of the Motive PC")
    local_address: str = Field(
        "127.0.0.1", description="IPv4 address of this PC's interface toward Motive (0.0.0.0: any)"
    )
    command_port: int = Field(1510, ge=1, le=65535, description="Motive's command port")
    data_port: int = Field(
        1511, ge=1, le=65535, description="multicast data port (unicast frames arrive on the command socket)"
    )
    multicast_group: str = Field("239.255.42.99", description="Motive's multicast group")
    use_multicast: bool = Field(False, description="true if Motive's transmission type is Multicast")
    rigid_body_id: int | None = Field(
        None, ge=-(2**31), le=2**31 - 1, description="streaming id of the body; exactly one of id and name"
    )
    rigid_body_name: str | None = Field(
        None,
        min_length=1,
        max_length=255,
        description="asset name of the body in Motive; exactly one of id, name",
    )
    motive_in_world: MotiveRegistrationConfig = Field(
        MotiveRegistrationConfig(), description="registration: pose of the (Z-up) Motive frame in W"
    )
    protocol_version: Literal["3.0", "3.1", "4.0", "4.1"] | None = Field(
        None, description="decode as this NatNet version instead of the one SERVERINFO announces"
    )
    frame_timeout_s: float = Field(
        0.25, gt=0.0, le=5.0, description="no frame for this long: health reports no_frames [s]"
    )
    connect_retry_s: float = Field(
        1.0, ge=0.05, le=10.0, description="resend NAT_CONNECT / REQUEST_MODELDEF while unanswered [s]"
    )
    keepalive_interval_s: float = Field(1.0, ge=0.1, le=10.0, description="unicast keep-alive period [s]")
    socket_timeout_s: float = Field(
        0.05, ge=0.005, le=0.5, description="reader thread wake-up period; bounds how long close() waits [s]"
    )

    @field_validator("server_address", "local_address")
    @classmethod
    def _is_ipv4(cls, address: str) -> str:
        return _ipv4(address)

    @field_validator("multicast_group")
    @classmethod
    def _is_multicast(cls, group: str) -> str:
        if not ipaddress.IPv4Address(_ipv4(group)).is_multicast:
            raise ValueError(f"{group!r} is not an IPv4 multicast address (224.0.0.0 to 239.255.255.255)")
        return group

    @model_validator(mode="after")
    def _one_body_selector(self) -> NatNetConfig:
        if (self.rigid_body_id is None) == (self.rigid_body_name is None):
            raise ValueError("set exactly one of rigid_body_id and rigid_body_name")
        return self
