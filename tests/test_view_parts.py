"""The browser view's parts without a browser: the recording's timeline, the newest-message holder,
the drawer's nodes (over a fake viser scene), the commands' reply lines and the command's arguments."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from kit.realtime import free_port

from apps.cli import main
from apps.view.cli import live_config
from apps.view.controls import reply_text
from apps.view.draw import SceneDrawer
from apps.view.live import _Newest
from apps.view.player import Playhead, RecordingError, load_recording
from apps.view.scene import Box, Scene, Segments, Sphere
from daemon.clock import SimulatedClock
from daemon.config import Config, parse_config
from protocol.commands import CommandReplyMessage
from protocol.session import SessionMessage

RECORDINGS = Path(__file__).parent / "recordings"


def test_the_playhead_plays_pauses_changes_speed_seeks_and_stops_at_the_end() -> None:
    wall = SimulatedClock()
    head = Playhead(10.0, 13.0, wall.now)
    wall.advance(5.0)
    assert head.time_s() == 10.0 and not head.playing  # paused until played
    head.play()
    wall.advance(1.0)
    assert head.time_s() == pytest.approx(11.0)
    head.set_speed(0.5)
    wall.advance(1.0)
    assert head.time_s() == pytest.approx(11.5)
    head.pause()
    wall.advance(10.0)
    assert head.time_s() == pytest.approx(11.5)
    head.seek(12.5)
    head.set_speed(4.0)
    head.play()
    wall.advance(1.0)
    assert head.time_s() == 13.0 and not head.playing  # the end stops it
    head.play()  # from the start again
    assert head.time_s() == 10.0
    head.seek(-3.0)
    assert head.time_s() == 10.0
    with pytest.raises(ValueError, match="must be > 0"):
        head.set_speed(0.0)


def test_a_recording_gives_its_states_events_and_configuration() -> None:
    recording = load_recording(RECORDINGS / "joystick-jaco2.mcap")
    assert recording.config.robot.model == "jaco2" and recording.complete
    assert len(recording.states) > 500 and recording.events
    assert list(recording.times_s) == sorted(recording.times_s)
    arm = next(e for e in recording.events if e.kind == "status" and "-> armed" in e.detail)
    assert recording.states[recording.index_at(arm.t)].t <= arm.t < recording.states[
        recording.index_at(arm.t) + 1
    ].t  # fmt: skip
    assert recording.index_at(-1.0) == 0 and recording.index_at(1e9) == len(recording.states) - 1
    assert recording.session_at(arm.t) is None  # not a session's recording
    assert "status: " in recording.event_label(arm)


def test_a_file_without_states_cannot_be_played(tmp_path: Path) -> None:
    path = tmp_path / "empty.mcap"
    path.write_bytes(b"not an mcap file")
    with pytest.raises(RecordingError, match="no state to show"):
        load_recording(path)


def test_the_newest_payload_replaces_the_older_and_counts_it() -> None:
    newest = _Newest()
    for payload in (b"1", b"2", b"3"):
        newest.put(payload)
    assert newest.take() == b"3" and newest.take() is None
    newest.put(b"4")
    assert newest.take() == b"4"
    assert (newest.received, newest.replaced) == (4, 2)


class _FakeNode:
    def __init__(self, api: _FakeScene, name: str, **props: Any) -> None:
        self.api, self.name, self.props, self.visible = api, name, props, True

    def remove(self) -> None:
        self.api.removed.append(self.name)

    def __setattr__(self, key: str, value: Any) -> None:
        if key in ("position", "points", "wxyz"):
            self.api.moves.append((self.name, key))
        object.__setattr__(self, key, value)


class _FakeScene:
    """viser's scene API as the drawer uses it: add_* returns a node with settable properties."""

    def __init__(self) -> None:
        self.made: list[str] = []
        self.moves: list[tuple[str, str]] = []
        self.removed: list[str] = []

    def _add(self, name: str, **props: Any) -> _FakeNode:
        self.made.append(name)
        return _FakeNode(self, name, **props)

    add_icosphere = add_box = add_line_segments = add_point_cloud = add_frame = _add


def _scene(x: float, radius_m: float = 0.02, with_box: bool = True) -> Scene:
    box = Box("/box", (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0), (0.1, 0.1, 0.1), (1, 2, 3), False, 0.5)
    return Scene(
        spheres=(Sphere("/ball", (x, 0.0, 0.0), radius_m, (255, 0, 0)),),
        segments=(Segments("/line", np.zeros((1, 2, 3)), (0, 255, 0), 0.01),),
        points=(),
        boxes=(box,) if with_box else (),
        frames=(),
        text=(),
    )


def test_the_drawer_makes_each_node_once_moves_it_then_hides_and_shows_it() -> None:
    api = _FakeScene()
    drawer = SceneDrawer(api)
    drawer.draw(_scene(0.0))
    assert sorted(api.made) == ["/ball", "/box", "/line"]
    drawer.draw(_scene(0.5, with_box=False))
    assert sorted(api.made) == ["/ball", "/box", "/line"]  # moved, not made again
    assert ("/ball", "position") in api.moves
    moves = len(api.moves)
    drawn_again = _scene(0.5, with_box=False)
    drawn_again.segments[0].points_in_world[...] = 0.0  # equal values, another array
    drawer.draw(drawn_again)
    assert len(api.moves) == moves  # nothing changed: nothing sent
    nodes = drawer._nodes
    assert nodes["/box"].visible is False and nodes["/ball"].visible is True
    drawer.draw(_scene(0.5, radius_m=0.05))  # another radius: made anew
    assert api.removed == ["/ball"] and api.made.count("/ball") == 2
    assert nodes["/box"].visible is True


def test_a_reply_reads_as_the_command_line_prints_it() -> None:
    refused = CommandReplyMessage(command="arm", accepted=False, status="disarmed", reason="body_stale")
    assert reply_text("arm", None, refused) == "arm: refused: body_stale (status disarmed)"
    switched = CommandReplyMessage(command="mode", accepted=True, status="armed", reason=None)
    assert reply_text("mode", "body", switched) == "mode body: mode body (status armed)"
    assert reply_text("stop", None, None) == "stop: no daemon answered"


def test_live_options_with_a_recording_are_an_argument_error(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["view", str(RECORDINGS / "body-gen3.mcap"), "--connect", "tcp/127.0.0.1:7447"]) == 2
    assert "--connect is for the live view" in capsys.readouterr().err
    assert main(["view", "--user", "viewer"]) == 2
    assert "--user and --password-file go together" in capsys.readouterr().err


def test_a_file_that_is_not_a_recording_fails_naming_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["view", str(tmp_path / "missing.mcap"), "--port", "0"]) == 1
    assert "missing.mcap: no state to show (cannot open" in capsys.readouterr().err


def test_a_connect_endpoint_and_a_user_make_the_viewer_a_client_of_that_daemon_with_that_login() -> None:
    lab = parse_config({"zenoh": {"security": {
        "user": "bodylink", "password_file": "zenoh.password", "dictionary_file": "users.txt",
        "access_control": {"enabled": True, "may_command": ["bodylink"]},
    }}})  # fmt: skip
    config = live_config(lab, "tcp/192.168.1.30:7447", "viewer", "viewer.password")
    assert config.zenoh.connect == ("tcp/192.168.1.30:7447",) and config.zenoh.listen == ()
    security = config.zenoh.security
    assert (security.user, security.password_file) == ("viewer", "viewer.password")
    assert security.access_control == lab.zenoh.security.access_control
    assert live_config(Config(), None, None, None) == Config()  # the daemon of the config, as it is


def _session(t_s: float, phase: str) -> SessionMessage:
    return SessionMessage(
        t=t_s, participant="P07", phase=phase, trial_index=0, trial_name="Joystick 1", trial_mode="joystick",
        trial_count=7, trials_complete=0, attempt=None, target_index=None, target_count=None,
        target_position_in_world=None, target_radius_m=None, gain_m_s=0.2, gains_m_s=(0.2,), gain_kept=True,
        prompt="",
    )  # fmt: skip


def test_the_session_message_shown_is_the_last_one_before_the_moment() -> None:
    recording = load_recording(RECORDINGS / "body-gen3.mcap")
    rest, trial = _session(1.0, "rest"), _session(2.0, "trial")
    recording = dataclasses.replace(recording, sessions=((1.0, rest), (2.0, trial)))
    assert recording.session_at(0.5) is None
    assert recording.session_at(1.0) is rest and recording.session_at(1.99) is rest
    assert recording.session_at(2.0) is trial and recording.session_at(99.0) is trial


@pytest.mark.realtime  # a Zenoh session's connection refused on a loopback port
def test_no_daemon_at_the_endpoint_fails_the_live_view_naming_it(capsys: pytest.CaptureFixture[str]) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    assert main(["view", "--connect", endpoint, "--port", str(free_port())]) == 1
    assert f"the viewer cannot reach a daemon at {endpoint}: Unable to connect" in capsys.readouterr().err
