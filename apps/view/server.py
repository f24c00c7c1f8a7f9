"""The viewer's web server: a viser scene in W (z up), the status text, and the display loop.

:class:`ViewerServer` owns the viser server, the scene's drawer and the status panel;
:func:`display_loop` calls a frame function at the display rate until told to stop, on the thread
that calls it. Each frame is one atomic update, so a browser never shows half a scene.
"""

from __future__ import annotations

import contextlib
import io
import logging
import threading
import time
from collections.abc import Callable
from typing import Any

import viser

from apps.view.draw import SceneDrawer
from apps.view.scene import FixedBoxes, RobotLinks, Scene, build_scene
from protocol.session import SessionMessage
from protocol.state import StateMessage

# Behind the arm's right, above: the arm, the targets' sphere and the participant facing it (the
# loopback default places them 1.5 m apart along x) in one view, none hiding another.
CAMERA_POSITION_IN_WORLD = (-0.5, -1.7, 1.3)
CAMERA_LOOK_AT_IN_WORLD = (0.8, 0.1, 0.4)
CAMERA_FOV_RAD = 0.8

_log = logging.getLogger("bodylink.view")


class ViewerServer:
    """A viser server that shows states of one daemon (live or recorded).

    Args:
        robot: the arm's kinematics.
        fixed: the configured workspace and keep-out boxes.
        host: the address to serve on.
        port: the HTTP port (0: any free one).
        title: the page's label.
    """

    def __init__(
        self, robot: RobotLinks, fixed: FixedBoxes, host: str, port: int,
        title: str = "bodylink",
    ) -> None:  # fmt: skip
        self.robot = robot
        self.fixed = fixed
        # viser prints a banner on stdout whatever ``verbose`` says; the command prints its own URL line.
        with contextlib.redirect_stdout(io.StringIO()):
            self.server: Any = viser.ViserServer(host=host, port=port, label=title, verbose=False)
        self.server.scene.set_up_direction("+z")
        self.server.initial_camera.position = CAMERA_POSITION_IN_WORLD
        self.server.initial_camera.look_at = CAMERA_LOOK_AT_IN_WORLD
        self.server.initial_camera.fov = CAMERA_FOV_RAD
        self.server.scene.add_grid("/floor", width=3.0, height=3.0, cell_size=0.1, section_size=0.5)
        self.drawer = SceneDrawer(self.server.scene)
        self.status = self.server.gui.add_markdown("waiting for the daemon's state ...")
        self.last_scene: Scene | None = None

    @property
    def port(self) -> int:
        return int(self.server.get_port())

    def show(
        self, state: StateMessage, session: SessionMessage | None, loop_rate_hz: float | None,
        dropped: int | None,
    ) -> Scene:  # fmt: skip
        """Draw one state and its text; returns the scene drawn."""
        scene = build_scene(state, self.robot, self.fixed, session, loop_rate_hz, dropped)
        with self.server.atomic():
            self.drawer.draw(scene)
            self.status.content = "  \n".join(scene.text)
        self.last_scene = scene
        return scene

    def say(self, text: str) -> None:
        """Replace the status text (before any state arrived, or when none comes)."""
        self.status.content = text

    def close(self) -> None:
        self.server.stop()


def display_loop(frame: Callable[[], object], stop: threading.Event, rate_hz: float) -> None:
    """Call ``frame`` every ``1 / rate_hz`` [s] until ``stop`` is set; a late frame is not caught up
    (the display shows the newest state, so a skipped frame loses nothing). A frame that raises is
    logged and the loop goes on: a bad message must not end the view."""
    period_s = 1.0 / rate_hz
    next_s = time.monotonic()
    while not stop.is_set():
        try:
            frame()
        except Exception:
            _log.exception("a frame of the view failed")
        next_s = max(next_s + period_s, time.monotonic())
        stop.wait(max(0.0, next_s - time.monotonic()))
