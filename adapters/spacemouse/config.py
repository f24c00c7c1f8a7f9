"""Configuration of the 3Dconnexion SpaceMouse joystick adapter (``inputs.joystick.kind: spacemouse``).

Only the device side lives here: which device to open, how often to poll it, when a silent
non-zero value counts as stuck and how often to try to reconnect. The mapping of the device axes
to the world frame, the gain and the deadband belong to ``inputs.joystick_mapping`` (the daemon).

The model repeats the project's config style (``extra="forbid"``, frozen, units in key names)
instead of importing ``daemon.config.models.StrictModel``: that module will import this one for its
``JoystickInputConfig`` union, and the import must not go round in a circle. Defaults are given as
``default=`` so that type checkers see them.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from adapters.config_base import StrictModel


class SpaceMouseConfig(StrictModel):
    """A SpaceMouse read through ``pyspacemouse`` (HID), translations only.

    Attributes:
        kind: discriminator of the joystick slot.
        device_name: a ``pyspacemouse`` device name (``SpaceMouseCompact``, ``SpaceNavigator``...);
            None opens the first supported device found.
        device_index: which one of several matching devices, in HID enumeration order.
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
        description="pyspacemouse device name (SpaceMouseCompact, ...); null: first found",
    )
    device_index: int = Field(
        default=0, ge=0, le=15, description="which of several matching devices, enumeration order"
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
