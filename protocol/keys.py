"""Every Zenoh key expression of bodylink, in one place (never build key strings elsewhere).

All keys live under a configurable prefix, ``bodylink`` by default.
"""

from __future__ import annotations

from dataclasses import dataclass

DAEMON_COMMANDS = ("arm", "disarm", "stop", "reattach", "mode", "attach", "detach")
"""The commands of the control loop itself (``bodylink arm``, ...)."""
SESSION_COMMANDS = ("next", "abort", "redo", "gain", "keep")
"""The commands of a study session (``bodylink session next``, ...): refused by a daemon that runs none."""
COMMANDS = (*DAEMON_COMMANDS, *SESSION_COMMANDS)


@dataclass(frozen=True)
class Keys:
    """Key expressions under ``prefix``.

    Attributes:
        prefix: the common first chunk(s), for example ``bodylink`` or ``lab2/bodylink``.
    """

    prefix: str = "bodylink"

    @property
    def state(self) -> str:
        """The daemon's state, one JSON message per tick (``protocol.state.StateMessage``)."""
        return f"{self.prefix}/state"

    @property
    def state_display(self) -> str:
        """The same state messages at a display's rate (``zenoh.display_rate_hz``): what a viewer
        subscribes to, so that drawing the scene costs the daemon a few puts a second, not one a tick."""
        return f"{self.prefix}/state/display"

    @property
    def session(self) -> str:
        """A study session's progress, one JSON message per change (``protocol.session.SessionMessage``)."""
        return f"{self.prefix}/session"

    def command(self, name: str) -> str:
        """Queryable of one operator command (``arm``, ``stop``, ...)."""
        if name not in COMMANDS:
            raise ValueError(f"unknown command {name!r}; known: {', '.join(COMMANDS)}")
        return f"{self.prefix}/cmd/{name}"

    @property
    def headset_pose(self) -> str:
        """Head pose published by the AR headset app."""
        return f"{self.prefix}/headset/pose"

    @property
    def headset_gaze(self) -> str:
        """Gaze ray published by an AR headset with eye tracking (``protocol.gaze``)."""
        return f"{self.prefix}/headset/gaze"

    @property
    def headset_alive(self) -> str:
        """Liveliness token declared by a connected headset app."""
        return f"{self.prefix}/headset/alive"

    def bridged_input(self, slot: str, name: str = "default") -> str:
        """Samples of an input adapter running as a bridge process (``slot`` is body or joystick)."""
        if slot not in ("body", "joystick"):
            raise ValueError(f"unknown input slot {slot!r}; known: body, joystick")
        return f"{self.prefix}/input/{slot}/{name}"
