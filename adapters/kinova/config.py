"""Configuration of the Kinova Gen3 robot adapter over Kortex (``robot.adapter.kind: kortex``).

The model repeats the project's config style (``extra="forbid"``, frozen, units in key names)
instead of importing ``daemon.config.models.StrictModel``: that module imports this one for its
``RobotAdapterConfig`` union, and the import must not go round in a circle.
"""

from __future__ import annotations

import ipaddress
from typing import Literal

from pydantic import Field, SecretStr, field_validator, model_validator

from common.config_base import StrictModel

# Kortex processes high-level commands every 25 ms: a faster stream only queues inside the robot.
KORTEX_MAX_COMMAND_RATE_HZ = 40.0


class KortexRobotConfig(StrictModel):
    """A Kinova Gen3 driven with joint speeds through Kinova's ``kortex_api``.

    Attributes:
        kind: discriminator of the robot adapter slot.
        ip_address: the robot's IPv4 address (Kinova's factory default 192.168.1.10). Kortex's
            transports open IPv4 sockets only, so an IPv6 address (or a host name) is refused here
            rather than failing at the first connect.
        username / password: Kortex login (factory default admin / admin).
        tcp_port: Kortex TCP port of the base client (10000).
        udp_port: Kortex UDP port of the cyclic feedback client (10001).
        joint_count: actuators of the arm (Gen3: 7, or 6 for the 6-DOF version).
        connection_inactivity_timeout_ms: the robot's own watchdog [ms]: it stops the motions of a
            session from which nothing has arrived this long. Kortex's ``SessionManager`` sends a
            ``KeepAlive`` from a thread of its own after 150 ms without traffic, so this fires only
            when the whole process freezes or the link drops, never when the control loop alone
            stalls (the daemon's loop watchdog covers that). It must stay well above those 150 ms
            (at least 300), and as low as normal operation allows past that.
        session_inactivity_timeout_ms: the robot closes a session idle this long [ms].
        command_rate_hz: most joint speed commands sent per second [Hz], at most 40.
        rpc_timeout_ms: bound on each call on the control path (commands, feedback, stop) [ms], at
            least 50: a round trip must be able to meet it, since a command whose answer timed
            out may still run on the arm.
        close_step_timeout_s: bound on each step of ``close()`` (close a session, disconnect) [s].
    """

    kind: Literal["kortex"] = "kortex"
    ip_address: str = Field("192.168.1.10", description="robot IPv4 address (Kortex has no IPv6)")
    username: str = Field("admin", min_length=1, description="Kortex user name")
    password: SecretStr = Field(SecretStr("admin"), description="Kortex password (never logged)")
    tcp_port: int = Field(10000, ge=1, le=65535, description="Kortex TCP port (BaseClient)")
    udp_port: int = Field(10001, ge=1, le=65535, description="Kortex UDP port (BaseCyclicClient)")
    joint_count: int = Field(7, ge=6, le=7, description="actuators of the Gen3 (7, or 6 for the 6-DOF arm)")
    # The floor is twice the SessionManager's keep-alive interval: below it, an idle but healthy
    # session (nothing to send but keep-alives, each up to 10 ms late) could be timed out.
    connection_inactivity_timeout_ms: int = Field(
        500,
        ge=300,
        le=2000,
        description="robot-side watchdog [ms]: stops the motion when the process freezes or the link "
        "drops (the SessionManager's keep-alive thread hides a stalled loop from it)",
    )
    session_inactivity_timeout_ms: int = Field(
        60000, ge=1000, le=3_600_000, description="robot closes a session idle this long [ms]"
    )
    command_rate_hz: float = Field(
        KORTEX_MAX_COMMAND_RATE_HZ,
        gt=0.0,
        le=KORTEX_MAX_COMMAND_RATE_HZ,
        description="most joint speed commands per second, whatever the loop rate [Hz]",
    )
    # A timed-out command may still reach the arm and run, and the adapter then believes it failed:
    # the bound must be one that a round trip through the robot's controller can meet, hence a
    # floor of 50 ms rather than a few ms.
    rpc_timeout_ms: int = Field(
        100, ge=50, le=2000, description="bound on each command, feedback and stop call [ms]"
    )
    close_step_timeout_s: float = Field(
        1.0, gt=0.0, le=5.0, description="bound on each close step (session close, disconnect) [s]"
    )

    @field_validator("ip_address")
    @classmethod
    def _is_an_ipv4_address(cls, value: str) -> str:
        try:
            ipaddress.IPv4Address(value)
        except ValueError:
            raise ValueError(
                "must be an IPv4 address like 192.168.1.10 (Kortex's transports open IPv4 sockets "
                "only: no IPv6 address, no host name)"
            ) from None
        return value

    @model_validator(mode="after")
    def _ports_differ(self) -> KortexRobotConfig:
        if self.tcp_port == self.udp_port:
            raise ValueError(f"tcp_port and udp_port must differ (both {self.tcp_port})")
        return self

    @property
    def min_command_interval_s(self) -> float:
        """Shortest time between two joint speed commands [s]."""
        return 1.0 / self.command_rate_hz
