"""``bodylink view``: the daemon's scene in a web browser, live or from a recording.

    bodylink view [--config PATH] [--connect ENDPOINT] [--user U --password-file F] [--host H] [--port P]
    bodylink view FILE [--host H] [--port P]

Live, the viewer is a Zenoh client of the daemon of ``--config`` (its prefix, its endpoints, its
robot and boxes; the built-in loopback config by default), or of the daemon at ``--connect``
(another machine: ``tcp/192.168.1.30:7447``). With a FILE it plays that recording (its own
configuration). It serves the page on ``http://<host>:<port>`` (127.0.0.1:8080 by default: the page
sends commands, so it stays on this machine unless ``--host`` says otherwise) until Ctrl-C.
Exit status: 0 after Ctrl-C or SIGTERM, 1 when the daemon cannot be reached or the file not played,
2 for a bad config.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from daemon.config import Config, ConfigError, load_config
from daemon.config.zenoh_security import ZenohSecurityConfig
from daemon.report.zenoh_session import ZenohError

if TYPE_CHECKING:  # viser and the scene are imported by the command itself, not by every bodylink command
    from apps.view.controls import CommandPanel
    from apps.view.server import ViewerServer
    from apps.view.timeline import TimelinePanel

DEFAULT_HOST = "127.0.0.1"
"""The page sends commands: it is served on this machine only unless ``--host`` says otherwise."""
DEFAULT_PORT = 8080
DEFAULT_DISPLAY_RATE_HZ = 30.0
EXIT_FAILURE = 1
EXIT_CONFIG = 2
VIEWER_NICENESS = 10
"""The viewer yields the CPU to the daemon beside it (the daemon runs at 0, or SCHED_FIFO as a service)."""
QUIET_AFTER_S = 2.0
"""No state for this long [s]: the page says so (the daemon stopped, or the network is down)."""


def add_parser(commands: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add ``view`` to ``bodylink``'s ``add_subparsers()`` object."""
    view = commands.add_parser("view", help="the 3D scene in a web browser: of the daemon, or of a recording")
    view.add_argument("file", nargs="?", help="a recording (.mcap) to play; without it, the live daemon")
    view.add_argument("--config", help="the daemon's YAML config (zenoh section, robot, boxes); live only")
    view.add_argument("--connect", help="the daemon's Zenoh endpoint, e.g. tcp/192.168.1.30:7447; live only")
    view.add_argument("--user", help="this viewer's Zenoh user, for a daemon with zenoh.security")
    view.add_argument("--password-file", help="the file holding that user's password (mode 600)")
    view.add_argument("--host", default=DEFAULT_HOST, help=f"address to serve the page on ({DEFAULT_HOST})")
    view.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"HTTP port ({DEFAULT_PORT})")
    view.add_argument("--rate-hz", type=float, default=DEFAULT_DISPLAY_RATE_HZ, help="display rate [Hz] (30)")


@dataclass
class Viewer:
    """A started viewer: its server, what one frame does, and what closes it."""

    view: ViewerServer
    frame: Callable[[], None]
    closers: list[Callable[[], None]] = field(default_factory=list)
    panel: CommandPanel | None = None
    summary: Callable[[], str] | None = None
    """A line for the end of the run (live: the states received, drawn and not drawn)."""

    def close(self) -> None:
        for close in reversed(self.closers):
            close()


def live_config(config: Config, connect: str | None, user: str | None, password_file: str | None) -> Config:
    """``config`` with the daemon at ``connect`` (if given) and this viewer's credentials (if given)."""
    zenoh = config.zenoh
    if connect is not None:
        zenoh = zenoh.model_copy(update={"listen": (), "connect": (connect,)})
    if user is not None:
        # Only the login changes: a client session reads no dictionary and applies no access control.
        security = zenoh.security.model_dump()
        security.update(user=user, password_file=password_file)
        zenoh = zenoh.model_copy(update={"security": ZenohSecurityConfig.model_validate(security)})
    return config.model_copy(update={"zenoh": zenoh})


def open_live(config: Config, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT) -> Viewer:
    """The live viewer of the daemon of ``config`` (raises ZenohError when none can be reached)."""
    from apps.view.controls import CommandPanel, zenoh_sender
    from apps.view.live import LiveFeed
    from apps.view.scene import FixedBoxes, RobotLinks, TickRate
    from apps.view.server import ViewerServer

    feed = LiveFeed(config.zenoh)
    try:
        view = ViewerServer(RobotLinks.from_config(config), FixedBoxes.from_config(config), host, port)
    except BaseException:
        feed.close()
        raise
    panel = CommandPanel(view.server.gui, zenoh_sender(config.zenoh))
    rate = TickRate()
    last_state_s = [time.monotonic()]
    drawn = [0]

    def frame() -> None:
        state = feed.newest_state()
        now_s = time.monotonic()
        if state is None:
            if now_s - last_state_s[0] > QUIET_AFTER_S:
                view.say(f"no state from the daemon for {now_s - last_state_s[0]:.0f} s")
            return
        last_state_s[0] = now_s
        panel.show_mode(state.mode)
        view.show(state, feed.session(), rate.add(state.t, state.seq), feed.counts().replaced)
        drawn[0] += 1

    def summary() -> str:
        counts = feed.counts()
        return (
            f"{counts.received} states received, {drawn[0]} drawn, {counts.replaced} not drawn (a newer "
            f"one came first), {counts.undecodable} undecodable"
        )

    return Viewer(view, frame, [feed.close, view.close], panel, summary)


def open_player(
    path: str, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT
) -> tuple[Viewer, TimelinePanel]:
    """The player of the recording ``path`` (raises RecordingError when it cannot be played)."""
    from apps.view.player import Playhead, load_recording
    from apps.view.scene import FixedBoxes, RobotLinks
    from apps.view.server import ViewerServer
    from apps.view.timeline import TimelinePanel

    recording = load_recording(path)
    config = recording.config
    view = ViewerServer(RobotLinks.from_config(config), FixedBoxes.from_config(config), host, port, path)
    timeline = TimelinePanel(view, recording, Playhead(recording.start_s, recording.end_s, time.monotonic))
    return Viewer(view, timeline.frame, [view.close]), timeline


def run(args: argparse.Namespace) -> int:
    """Run ``bodylink view`` until SIGINT or SIGTERM; return the exit status."""
    from apps.view.player import RecordingError
    from apps.view.server import display_loop

    live_only = [name for name in ("config", "connect", "user") if getattr(args, name) is not None]
    if args.file is not None and live_only:
        print(
            f"bodylink: --{live_only[0]} is for the live view (a recording holds its config)", file=sys.stderr
        )
        return EXIT_CONFIG
    if not args.rate_hz > 0.0:
        print("bodylink: --rate-hz must be > 0", file=sys.stderr)
        return EXIT_CONFIG
    if (args.user is None) != (args.password_file is None):
        print("bodylink: --user and --password-file go together", file=sys.stderr)
        return EXIT_CONFIG
    try:
        if args.file is not None:
            viewer, _ = open_player(args.file, args.host, args.port)
        else:
            config = live_config(load_config(args.config), args.connect, args.user, args.password_file)
            viewer = open_live(config, args.host, args.port)
    except (ZenohError, RecordingError, OSError) as error:  # OSError: the port is taken, say
        print(f"bodylink: {error}", file=sys.stderr)
        return EXIT_FAILURE
    except (ConfigError, ValueError) as error:  # a config, or credentials, this viewer cannot use
        print(f"bodylink: invalid config\n{error}", file=sys.stderr)
        return EXIT_CONFIG
    os.nice(VIEWER_NICENESS)  # a display must never take the control loop's core
    stop = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stop.set())
    print(f"bodylink view: http://{args.host}:{viewer.view.port}", flush=True)
    try:
        display_loop(viewer.frame, stop, args.rate_hz)
    finally:
        if viewer.summary is not None:
            print(f"bodylink view: {viewer.summary()}", flush=True)
        viewer.close()
    return 0
