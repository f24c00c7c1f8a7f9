"""The operator sub-commands of ``bodylink``: send a command to a running daemon, or read its status.

    bodylink arm|disarm|stop|reattach [--config PATH] [--timeout S]
    bodylink mode {joystick,body,dual,mixed,bubble} [--config PATH] [--timeout S]
    bodylink status [--config PATH] [--timeout S]
    bodylink check-joystick [--config PATH] [--timeout S] [--participant-at X Y Z]

A study session's commands (``next``, ``abort``, ``redo``, ``gain``, ``keep``) are verbs of
``bodylink session`` (:mod:`apps.session_cli`), sent with :func:`send_and_print` like these.

The config is the daemon's own (its ``zenoh`` section names the prefix and the endpoints to reach
it). Each prints one line: ``armed``, ``refused: body_stale (status disarmed)``, or for ``status``
``stopping (mode dual): body_stale; last stop: body_stale``. Exit status: 0 when the command was
accepted (``status``: a state arrived), 1 when it was refused or no daemon answered.
``check-joystick`` needs no daemon: it opens the configured joystick itself
(:mod:`apps.commands.joystick_check`).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from typing import Any

from apps.commands import joystick_check
from apps.commands.client import daemon_endpoints, read_state, send_command
from common.vocabulary import MODES
from daemon.config.models import Config
from daemon.report.zenoh_session import ZenohError
from protocol.commands import CommandReplyMessage
from protocol.keys import DAEMON_COMMANDS, SESSION_COMMANDS, Keys

DEFAULT_TIMEOUT_S = 2.0
COMMAND_NAMES = (*DAEMON_COMMANDS, "status", "check-joystick")
"""Every sub-command :func:`run` handles: ``if args.command in COMMAND_NAMES: return run(config, args)``."""

EXIT_OK = 0
EXIT_REFUSED = 1

_HELP = {
    "arm": "arm the daemon (it starts disarmed; refused unless the inputs are fresh)",
    "disarm": "disarm: controlled stop, then hold",
    "stop": "controlled stop now, latched until re-armed",
    "reattach": "re-attach the virtual link to the current effector position",
    "mode": "switch the control mode",
    "attach": "attach the virtual link (a new t0 at the effector); detached, the arm holds still",
    "detach": "detach the virtual link: the arm holds still until the next attach",
    "status": "print the daemon's status, mode and reasons (one state message)",
}


def add_parsers(subparsers: Any) -> None:
    """Add the operator sub-commands to ``bodylink``'s ``add_subparsers()`` object."""
    joystick_check.add_parser(subparsers)
    for name in COMMAND_NAMES:
        if name == "check-joystick":
            continue
        parser: argparse.ArgumentParser = subparsers.add_parser(name, help=_HELP[name])
        if name == "mode":
            # Not dest="mode": bodylink's main() reads args.mode as the --mode override of a run.
            parser.add_argument("target_mode", choices=MODES, help="the control mode to switch to")
        parser.add_argument(
            "--config", help="the daemon's YAML config (its zenoh section: prefix, endpoints)"
        )
        parser.add_argument(
            "--timeout",
            type=float,
            default=DEFAULT_TIMEOUT_S,
            help=f"seconds to wait for the daemon (default: {DEFAULT_TIMEOUT_S:g})",
        )


def run(config: Config, args: argparse.Namespace) -> int:
    """Run the operator sub-command ``args.command``; print one line; return the exit status."""
    if args.command == "check-joystick":
        return joystick_check.run(config, args)
    if args.command == "status":
        return _guarded(config, args.timeout, lambda: _status(config, args.timeout))
    argument = args.target_mode if args.command == "mode" else None
    return send_and_print(config, args.command, argument, args.timeout)


def send_and_print(config: Config, name: str, argument: str | None, timeout_s: float) -> int:
    """Send one command to the daemon of ``config``, print the reply's line; return the exit status."""
    return _guarded(config, timeout_s, lambda: _command(config, name, argument, timeout_s))


def _guarded(config: Config, timeout_s: float, talk: Callable[[], int]) -> int:
    """Run ``talk`` (a query to the daemon) once the timeout and the config allow one; a Zenoh
    failure is a refusal with its message."""
    if not timeout_s > 0.0:
        print("bodylink: --timeout must be > 0", file=sys.stderr)
        return EXIT_REFUSED
    if not config.zenoh.enabled:
        print(
            "bodylink: zenoh.enabled is false in this config: that daemon serves no commands", file=sys.stderr
        )
        return EXIT_REFUSED
    try:
        return talk()
    except ZenohError as error:
        print(f"bodylink: {error}", file=sys.stderr)
        return EXIT_REFUSED


def _command(config: Config, name: str, argument: str | None, timeout_s: float) -> int:
    reply = send_command(config.zenoh, name, argument, timeout_s)
    if reply is None:
        print(_nobody_answered(config, Keys(config.zenoh.prefix).command(name), timeout_s), file=sys.stderr)
        return EXIT_REFUSED
    print(reply_line(reply, argument))
    return EXIT_OK if reply.accepted else EXIT_REFUSED


def reply_line(reply: CommandReplyMessage, argument: str | None = None) -> str:
    """One line for the operator.

    For example ``armed``, ``mode body (status armed)``, ``next (status disarmed)``,
    ``refused: body_stale (status disarmed)``.
    """
    if not reply.accepted:
        return f"refused: {reply.reason or 'no reason given'} (status {reply.status})"
    if reply.command == "mode" or reply.command in SESSION_COMMANDS:
        named = reply.command if argument is None else f"{reply.command} {argument}"
        line = f"{named} (status {reply.status})"
    else:
        line = reply.status
    return f"{line}: {reply.reason}" if reply.reason else line


def _status(config: Config, timeout_s: float) -> int:
    state = read_state(config.zenoh, timeout_s)
    if state is None:
        print(_nobody_answered(config, Keys(config.zenoh.prefix).state, timeout_s), file=sys.stderr)
        return EXIT_REFUSED
    reasons = f": {', '.join(state.reasons)}" if state.reasons else ""
    last_stop = f"; last stop: {state.stop_reason}" if state.stop_reason else ""
    print(f"{state.status} (mode {state.mode}){reasons}{last_stop}")
    return EXIT_OK


def _nobody_answered(config: Config, key: str, timeout_s: float) -> str:
    endpoints = ", ".join(daemon_endpoints(config.zenoh)) or "none (zenoh.listen and zenoh.connect are empty)"
    return f"bodylink: no daemon answered on {key} within {timeout_s:g} s (endpoints tried: {endpoints})"
