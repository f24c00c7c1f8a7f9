"""Configuration of the bridged inputs (``inputs.body.kind: zenoh``, ``inputs.joystick.kind: zenoh``).

The daemon takes the input from a bridge process (``bodylink bridge body|joystick --name NAME``)
over Zenoh instead of a local device. Only the daemon side is configured here: which bridge
(``name``, the last chunk of the key ``<prefix>/input/<slot>/<name>``) and when its silence counts
as a problem. The device itself is configured in the bridge's own config file.

The models use the shared :class:`common.config_base.StrictModel` (``extra="forbid"``, frozen,
no NaN), not ``daemon.config.models``: that module imports this one for its input unions, and the
import must not go round in a circle.
"""

from __future__ import annotations

import re
from typing import Literal

from pydantic import Field

from common.config_base import StrictModel

BRIDGE_NAME_PATTERN = r"^[A-Za-z0-9_\-]{1,64}$"
"""One key chunk: no ``/``, none of Zenoh's wildcard or verbatim characters (``*``, ``$``, ``?``, ``#``)."""


def check_bridge_name(name: str) -> str:
    """Return ``name`` if it can be a bridge's name in the key, else raise ValueError."""
    if not re.fullmatch(BRIDGE_NAME_PATTERN, name):
        raise ValueError(f"bridge name {name!r} must be 1 to 64 of A-Z a-z 0-9 _ -")
    return name


class ZenohBodyInputConfig(StrictModel):
    """Body pose from a bridge process (e.g. NatNet on the Motive PC) over Zenoh.

    The pose arrives already in W: the bridge's adapter applies the registration of the bridge's
    config. Staleness is judged on the daemon's receive stamps (the daemon's ``body_timeout_s``
    decides whether a sample is used; ``stale_after_s`` only names the reason in ``health()``).
    """

    kind: Literal["zenoh"] = "zenoh"
    name: str = Field(
        default="default",
        pattern=BRIDGE_NAME_PATTERN,
        description="the bridge's name (bodylink bridge --name): key <prefix>/input/body/<name>",
    )
    stale_after_s: float = Field(
        default=0.25,
        gt=0.0,
        le=5.0,
        description="no sample received for this long: health reports 'stale' [s]",
    )


class ZenohJoystickInputConfig(StrictModel):
    """Joystick deflection from a bridge process (e.g. a SpaceMouse on another PC) over Zenoh.

    A joystick at rest is silent (its bridge sends only new readings), so silence alone is not a
    fault; a non-zero deflection that stops being refreshed is (``"stuck"``).
    """

    kind: Literal["zenoh"] = "zenoh"
    name: str = Field(
        default="default",
        pattern=BRIDGE_NAME_PATTERN,
        description="the bridge's name (bodylink bridge --name): key <prefix>/input/joystick/<name>",
    )
    stale_after_s: float = Field(
        default=0.1,
        ge=0.02,
        le=1.0,
        description="a non-zero deflection not refreshed for this long: health reports 'stuck' [s]",
    )
