"""Configuration of the 3Dconnexion SpaceMouse joystick adapter (``inputs.joystick.kind: spacemouse``).

Only the device side lives here: which device (and interface) to open, how often to poll it, when
a silent non-zero value counts as stuck, when a device that never spoke is reported, and how often
to try to reconnect. The mapping of the device axes
to the world frame, the gain and the deadband belong to ``inputs.joystick_mapping`` (the daemon).

The model repeats the project's config style (``extra="forbid"``, frozen, units in key names)
instead of importing ``daemon.config.models.StrictModel``: that module will import this one for its
``JoystickInputConfig`` union, and the import must not go round in a circle. Defaults are given as
``default=`` so that type checkers see them.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from common.config_base import StrictModel


class SpaceMouseConfig(StrictModel):
    """A SpaceMouse read through ``pyspacemouse`` (HID), translations only.

    Attributes:
        kind: discriminator of the joystick slot.
        device_name: a device name of :mod:`adapters.spacemouse.devices` (``SpaceMouseCompact``,
            ``SpaceMouseWireless``, ``UniversalReceiver``...); None opens the first supported
            device found.
        device_index: which one of several matching physical devices, in HID enumeration order
            (a receiver's five interfaces are one device).
        interface: the USB interface number to read; None listens on every interface of the
            device and keeps the first that sends a data report (the Universal Receiver speaks
            for a SpaceMouse Wireless on interface 1, for a Pro Wireless on 0). Set it when
            several devices are paired to one receiver.
        paired_device: the device paired to a Universal Receiver (``SpaceMouseWireless`` or
            ``SpaceMouseProWireless``): it decides which buttons exist. None: only the two buttons
            every paired device has (index 0: left / menu, 1: right / fit).
        never_spoke_after_s: a connection that has not sent one data report for this long is
            reported ``"never_spoke"`` [s]: right after plug-in a device at rest is silent too,
            after this long the adapter cannot show that this device (or interface) works.
        poll_interval_s: pause between two drains of the HID queue [s]. Each ``read()`` of
            ``pyspacemouse`` parses at most one report, so the adapter drains until the queue is
            empty on every poll; the interval only bounds the added latency.
        stuck_timeout_s: a non-zero deflection not refreshed for this long is reported as
            ``"stuck"`` [s]. The Compact repeats its reports about every 8 ms while deflected.
        reconnect_interval_s: after an unplug, at most one reconnection attempt per this long [s].
    """

    kind: Literal["spacemouse"] = "spacemouse"
    device_name: str | None = Field(
        default=None,
        min_length=1,
        description="supported device name (SpaceMouseCompact, UniversalReceiver, ...); null: first found",
    )
    device_index: int = Field(
        default=0, ge=0, le=15, description="which of several matching physical devices, enumeration order"
    )
    interface: int | None = Field(
        default=None,
        ge=0,
        le=15,
        description="USB interface number to read; null: every interface, keep the first that reports",
    )
    paired_device: Literal["SpaceMouseWireless", "SpaceMouseProWireless"] | None = Field(
        default=None,
        description="device paired to a Universal Receiver (its buttons); null: left/menu, right/fit only",
    )
    never_spoke_after_s: float = Field(
        default=1.0,
        ge=0.0,
        le=60.0,
        description="a connection without one data report for this long is reported never_spoke [s]",
    )
    poll_interval_s: float = Field(
        default=0.001, gt=0.0, le=0.008, description="pause between two drains of the HID report queue [s]"
    )
    stuck_timeout_s: float = Field(
        default=0.1,
        ge=0.02,
        le=1.0,
        description="a non-zero deflection older than this is reported stuck [s]",
    )
    reconnect_interval_s: float = Field(
        default=1.0,
        ge=0.1,
        le=60.0,
        description="at most one reconnection attempt per this long after an unplug [s]",
    )
