"""The live view's command buttons: the daemon's own Zenoh commands, sent by the operator's client.

Arm, disarm, stop, re-attach, a mode switch and the session's "next trial" go through
:func:`apps.commands.client.send_command`, exactly as ``bodylink arm`` sends them (the same query,
the same request message, the config's credentials), and the reply's line (``stopping``, ``refused:
body_stale (status disarmed)``) shows under the buttons. The daemon decides: a user that may only
observe, or only stop, sees its other commands refused, as from any other client.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

from apps.commands.cli import reply_line
from apps.commands.client import send_command
from common.vocabulary import MODES
from daemon.config.models import ZenohConfig
from daemon.report.zenoh_session import ZenohError
from protocol.commands import CommandReplyMessage

COMMAND_TIMEOUT_S = 2.0

Sender = Callable[[str, str | None], CommandReplyMessage | None]
"""Sends one command (name, argument) and returns the daemon's reply, None when none answered."""

BUTTONS = (
    ("arm", "arm", "green"),
    ("disarm", "disarm", "gray"),
    ("stop", "stop", "red"),
    ("re-attach", "reattach", "blue"),
    ("next trial", "next", "violet"),
)
"""(label, command, colour) of each button; ``mode`` has its own dropdown and button."""


def zenoh_sender(zenoh: ZenohConfig, timeout_s: float = COMMAND_TIMEOUT_S) -> Sender:
    """A :data:`Sender` through the operator's command client to the daemon of ``zenoh``."""

    def send(name: str, argument: str | None) -> CommandReplyMessage | None:
        return send_command(zenoh, name, argument, timeout_s)

    return send


def reply_text(name: str, argument: str | None, reply: CommandReplyMessage | None) -> str:
    """The line shown after a command: the reply as ``bodylink <command>`` prints it."""
    named = name if argument is None else f"{name} {argument}"
    if reply is None:
        return f"{named}: no daemon answered"
    return f"{named}: {reply_line(reply, argument)}"


class CommandPanel:
    """The buttons, in a folder of the viser GUI.

    Args:
        gui: ``ViserServer.gui``.
        send: how a command reaches the daemon.
    """

    def __init__(self, gui: Any, send: Sender) -> None:
        self._send = send
        self._lock = threading.Lock()  # one command at a time, in the order clicked
        self.replies: list[str] = []
        self._daemon_mode: str | None = None
        with gui.add_folder("Commands"):
            for label, name, colour in BUTTONS:
                button = gui.add_button(label, color=colour)
                button.on_click(self._on_click(name))
            self._mode = gui.add_dropdown("mode", MODES, initial_value=MODES[0])
            gui.add_button("switch mode").on_click(lambda _: self.command("mode", self._mode.value))
            self._reply = gui.add_markdown("no command sent yet")

    def show_mode(self, mode: str) -> None:
        """Set the mode list to the daemon's mode (when it changes: a choice in progress stays)."""
        if mode != self._daemon_mode:
            self._daemon_mode = mode
            self._mode.value = mode

    def _on_click(self, name: str) -> Callable[[Any], object]:
        return lambda _: self.command(name, None)

    def command(self, name: str, argument: str | None) -> str:
        """Send one command (viser runs clicks on its own threads) and show the reply's line."""
        with self._lock:
            try:
                text = reply_text(name, argument, self._send(name, argument))
            except ZenohError as error:
                text = f"{name}: {error}"
            self.replies.append(text)
            self._reply.content = text
            return text
