"""The browser view end to end: a real daemon (loopback backend, real clock, its own process), the
viewer, and headless Chromium showing the page. The screenshots must hold the robot, the link, the
effector and the target in their colours where the camera the page reports puts them; a click on
"stop" must stop the daemon (seen in its state stream); a recording must play, and jumping to one of
its events must show that moment's scene."""

from __future__ import annotations

import re
import subprocess
import sys
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from kit.browser import VIEWPORT, chromium_page, pixels_of_hue, project, screenshot, skip_without_chromium
from kit.realtime import REAL_CLOCK_BODY_AGE_LIMITS, REAL_CLOCK_WATCHDOG_TIMEOUT_S, free_port, wait_until

from apps.commands.client import read_state
from apps.view.cli import Viewer, open_live, open_player
from apps.view.scene import DESIRED_RGB, EFFECTOR_RGB, LINK_RGB, ROBOT_RGB, TARGET_RGB, Scene
from apps.view.server import display_loop
from daemon.config import load_config
from protocol.state import StateMessage

pytestmark = [pytest.mark.realtime, pytest.mark.slow]

BODYLINK = Path(sys.executable).parent / "bodylink"
RECORDING = Path(__file__).parent / "recordings" / "body-gen3.mcap"
SCENE_TIMEOUT_S = 40.0  # software WebGL on a loaded two-core machine: the first frame takes seconds
MIN_PIXELS = 4
DISPLAY_RATE_HZ = 10.0  # what the page must follow: less than a person's 30 Hz, on a CPU shared with WebGL
# Behind the arm's right, above, at about 1.3 m from the effector: the points of the targets' sphere
# apart on the screen, and left of the page's centre (the GUI panel covers the right third).
CLOSE_CAMERA_POSITION = (0.0, -1.0, 1.0)
CLOSE_CAMERA_LOOK_AT = (0.8, 0.1, 0.4)


Where = dict[str, tuple[tuple[float, float], float, tuple[int, int, int]]]
"""Per object: its pixel (column, row) on the page, its radius there [px] and its colour."""


class _Running:
    """A viewer's display loop on a thread, which a test can freeze on a scene for a screenshot."""

    def __init__(self, viewer: Viewer) -> None:
        self.viewer = viewer
        self.frozen = threading.Event()
        self.freeze_on: Callable[[Scene], bool] = lambda scene: False
        self._stop = threading.Event()
        self._thread = threading.Thread(
            target=display_loop, args=(self._frame, self._stop, DISPLAY_RATE_HZ), daemon=True
        )
        self._thread.start()

    def _frame(self) -> None:
        if self.frozen.is_set():
            return
        self.viewer.frame()
        scene = self.viewer.view.last_scene
        if scene is not None and self.freeze_on(scene):
            self.frozen.set()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self.viewer.close()


def _looked_for(scene: Scene) -> dict[str, tuple[Any, float, tuple[int, int, int]]]:
    """Per object the test looks for: a point of W on it, its radius there [m] and its colour."""
    spheres = {sphere.name: sphere for sphere in scene.spheres}
    segments = {segments.name: segments for segments in scene.segments}
    effector, desired, target = spheres["/effector"], spheres["/desired"], spheres["/target/tolerance"]
    link = segments["/link"]
    robot = segments["/robot/links"].points_in_world
    longest = int(np.argmax(np.linalg.norm(robot[:, 1] - robot[:, 0], axis=1)))
    return {
        "effector": (effector.centre_in_world, effector.radius_m, EFFECTOR_RGB),
        "desired": (desired.centre_in_world, desired.radius_m, DESIRED_RGB),
        "target": (target.centre_in_world, target.radius_m, TARGET_RGB),
        # The link near the desired point (the body is beyond the page's right edge); the middle of the
        # arm's longest link.
        "link": (np.average(link.points_in_world[0], axis=0, weights=(1, 9)), link.thickness_m, LINK_RGB),
        "robot": (robot[longest].mean(axis=0), 0.5 * segments["/robot/links"].thickness_m, ROBOT_RGB),
    }


def _where(running: _Running, scene: Scene) -> Where | None:
    """Where the page's camera shows the objects of ``scene``; None before it can (no page, no link)."""
    clients = list(running.viewer.view.server.get_clients().values())
    if not clients or not {"/link", "/target/tolerance"} <= scene.names():
        return None
    camera, width, height = clients[0].camera, VIEWPORT["width"], VIEWPORT["height"]
    focal_px = (height / 2.0) / np.tan(camera.fov / 2.0)
    where: Where = {}
    for name, (point, radius_m, rgb) in _looked_for(scene).items():
        pixel = project(camera, point, width, height)
        if pixel is None:
            return None
        where[name] = (
            pixel,
            focal_px * radius_m / float(np.linalg.norm(np.subtract(point, camera.position))),
            rgb,
        )
    return where


def _covered(where: Where) -> set[str]:
    """Of two objects that overlap on the screen (the desired point sits in the effector after an arm,
    on the target once reached), the smaller one."""
    covered: set[str] = set()
    names = list(where)
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            (pa, ra, _), (pb, rb, _) = where[a], where[b]
            if np.hypot(pa[0] - pb[0], pa[1] - pb[1]) < ra + rb + 3.0:
                covered.add(a if ra < rb else b)
    return covered


def _wait_for_the_scene(page: Any, running: _Running, path: Path, expected: set[str]) -> None:
    """Freeze the view on the first scene in which the ``expected`` objects are apart on the screen,
    and wait until the page shows each of them in its colour where the camera puts it."""
    running.freeze_on = lambda scene: (w := _where(running, scene)) is not None and not expected & _covered(w)
    running.frozen.clear()
    wait_until(running.frozen.is_set, "a scene with its objects apart", timeout_s=SCENE_TIMEOUT_S)
    scene = running.viewer.view.last_scene
    assert scene is not None
    missing: dict[str, int] = {}

    def drawn() -> bool:
        now = _where(running, scene)  # the page's camera now (it reports every move)
        missing.clear()
        if now is None or expected & _covered(now):
            missing.update({"not on the screen, or covered": 0})
            return False
        image = screenshot(page)
        counts = {
            name: pixels_of_hue(image, now[name][0], now[name][2], max(2, int(now[name][1])))
            for name in expected
        }
        missing.update({name: count for name, count in counts.items() if count < MIN_PIXELS})
        return not missing

    try:
        wait_until(drawn, "the scene in the page", timeout_s=SCENE_TIMEOUT_S, poll_s=0.2)
    except AssertionError:
        page.screenshot(path=str(path))
        raise AssertionError(f"not in their colours: {missing} (screenshot {path})") from None
    finally:
        running.freeze_on = lambda scene: False
        running.frozen.clear()


def _look_closer(running: _Running) -> None:
    """The page's camera nearer the arm and the target (the default frames the participant too), once
    the page reported its own camera (else its first report would put the default one back)."""
    wait_until(lambda: bool(running.viewer.view.server.get_clients()), "the page connected", timeout_s=20.0)
    camera = next(iter(running.viewer.view.server.get_clients().values())).camera

    def reported() -> float:
        try:
            return float(camera.update_timestamp)
        except AssertionError:  # viser's way of saying: no report yet
            return 0.0

    wait_until(lambda: reported() > 0.0, "the page's camera", timeout_s=20.0)
    asked_s = reported()
    camera.position, camera.look_at = CLOSE_CAMERA_POSITION, CLOSE_CAMERA_LOOK_AT
    wait_until(
        lambda: reported() > asked_s and np.allclose(camera.position, CLOSE_CAMERA_POSITION, atol=1e-3),
        "the page's camera moved", timeout_s=20.0,
    )  # fmt: skip


def _daemon_config(folder: Path) -> Path:
    document = {
        "loop": {"rate_hz": 100.0},  # half the default's CPU: this test is not about the loop
        "control": {"mode": "body"},
        "zenoh": {"enabled": True, "mode": "peer", "listen": [f"tcp/127.0.0.1:{free_port()}"]},
        "inputs": {"body_age_limits": REAL_CLOCK_BODY_AGE_LIMITS},
        "safety": {"watchdog_timeout_s": REAL_CLOCK_WATCHDOG_TIMEOUT_S},
    }
    path = folder / "config.yaml"
    path.write_text(yaml.safe_dump(document))
    return path


@pytest.fixture
def daemon(tmp_path: Path) -> Iterator[tuple[Path, subprocess.Popen[str]]]:
    skip_without_chromium()
    config_path = _daemon_config(tmp_path)
    process = subprocess.Popen(
        [str(BODYLINK), "run", "--config", str(config_path), "--clock", "real"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        yield config_path, process
    finally:
        process.terminate()
        try:
            process.wait(timeout=10.0)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


def _state_when(config: Any, condition: Callable[[StateMessage], bool], what: str) -> StateMessage:
    found: list[StateMessage] = []

    def check() -> bool:
        state = read_state(config.zenoh, 1.0)
        if state is not None and condition(state):
            found.append(state)
            return True
        return False

    wait_until(check, what, timeout_s=20.0, poll_s=0.1)
    return found[0]


def test_the_live_page_draws_the_scene_and_its_stop_button_stops_the_daemon(daemon, tmp_path: Path) -> None:
    config_path, process = daemon
    config = load_config(config_path)
    armed = _state_when(
        config, lambda s: s.status == "armed" and s.target is not None and s.body_pose_in_world is not None,
        "the simulated participant armed, a target shown",
    )  # fmt: skip
    assert armed.mode == "body"
    running = _Running(open_live(config, "127.0.0.1", free_port()))
    try:
        with chromium_page() as page:
            page.goto(f"http://127.0.0.1:{running.viewer.view.port}")
            _look_closer(running)
            _wait_for_the_scene(
                page, running, tmp_path / "live.png", {"effector", "desired", "target", "link", "robot"}
            )
            wait_until(lambda: "status: armed" in page.inner_text("body"), "the status in the page")
            # 100 Hz of states, 10 Hz of frames: the page says how many it did not draw.
            not_drawn = re.search(r"states not drawn: (\d+)", page.inner_text("body"))
            assert not_drawn is not None and int(not_drawn.group(1)) > 0
            page.get_by_role("button", name="stop").click()
            stopped = _state_when(
                config, lambda s: s.status in ("stopping", "disarmed") and s.stop_reason is not None,
                "the daemon stopped",
            )  # fmt: skip
            assert stopped.stop_reason == "operator_stop:zenoh"
            wait_until(lambda: "stop: stopping" in page.inner_text("body"), "the reply in the page")
            # A session's command goes the same way; this daemon runs no session and says so.
            page.get_by_role("button", name="next trial").click()
            wait_until(lambda: "refused: unknown_command:next" in page.inner_text("body"), "the refusal")
            assert running.viewer.panel is not None
            assert running.viewer.panel.replies[0] == "stop: stopping"
            assert running.viewer.panel.replies[1].startswith("next: refused: unknown_command:next (status")
    finally:
        running.close()
    assert process.poll() is None, "the daemon runs on after the viewer closed"


def _page_time_s(page: Any) -> float:
    match = re.search(r"t: ([0-9.]+) s, tick", page.inner_text("body"))
    return -1.0 if match is None else float(match.group(1))


def test_the_recording_plays_and_its_event_list_jumps_to_that_moment(tmp_path: Path) -> None:
    skip_without_chromium()
    viewer, timeline = open_player(str(RECORDING), "127.0.0.1", free_port())
    recording = timeline.recording
    running = _Running(viewer)
    try:
        with chromium_page() as page:
            page.goto(f"http://127.0.0.1:{viewer.view.port}")
            wait_until(lambda: _page_time_s(page) == 0.0, "the first state in the page", timeout_s=20.0)
            page.get_by_role("button", name="play").click()
            wait_until(lambda: _page_time_s(page) > 0.5, "the recording playing in the page", timeout_s=20.0)
            page.get_by_role("button", name="pause").click()
            wait_until(lambda: not timeline.playhead.playing, "the pause")
            # The arm: the link shaped there (the desired point in the effector), the first target shown.
            page.get_by_label("events").click()
            page.get_by_role("option", name="disarmed -> armed: arm").click()
            event = next(e for e in recording.events if e.detail.endswith("disarmed -> armed: arm"))
            wait_until(lambda: _page_time_s(page) == round(event.t, 3), "the page at the event")
            shown = recording.states[recording.index_at(event.t)]
            assert shown.status == "armed" and shown.t == event.t
            assert "status: armed" in page.inner_text("body")
            scene = viewer.view.last_scene
            assert scene is not None
            effector = next(s for s in scene.spheres if s.name == "/effector")
            assert effector.centre_in_world == shown.effector_position_in_world
            _look_closer(running)
            # The desired point is in the effector's sphere there (the link was just shaped).
            _wait_for_the_scene(
                page, running, tmp_path / "recording.png", {"effector", "target", "link", "robot"}
            )
    finally:
        running.close()
