"""Failure mode: Motive restarts (same address, a new process) and gives the bodies other streaming ids.

The rule under test (``adapters/natnet/session.py``): a streaming id is valid only for the server
session it was resolved in. A new SERVERINFO, a reconnect, a frame counter that starts again and the
"tracked models changed" bit each begin a new session; until its model definitions arrive the
adapter hands out no sample (health ``no_model_def``), then it looks the body up again (by name: the
name's new id; by id: only while the id names the same asset). The NatNet tests run over real UDP on
127.0.0.1 against the fake Motive restarting as Motive does: a new process on the same ports, a new
SERVERINFO, the frame counter from 1, ids reassigned, its unicast clients forgotten.

- The daemon (the real loop on a simulated clock) across a restart never uses another body's pose,
  and follows the thorax under its new id only after a re-arm (the stop latched):
  ``test_restart_with_other_ids_never_follows_another_body`` (ids reassigned, thorax re-created).
- The adapter: ``test_restart_resolves_the_thorax_under_its_new_id``,
  ``test_thorax_recreated_under_a_new_id_is_found_without_a_daemon_restart``,
  ``test_frame_counter_restart_alone_requests_the_model_list`` (and a late datagram does not),
  ``test_no_sample_between_a_session_change_and_the_model_definitions`` (every trigger),
  ``test_a_configured_id_is_used_only_while_it_names_the_same_body``,
  ``test_a_reconnect_begins_a_session_without_an_id`` (its answer may be lost).
- Every sample is the thorax, whatever sessions come and go (hypothesis, datagrams handed to the
  adapter directly): ``test_every_sample_is_the_thorax_whatever_the_sessions``.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from dataclasses import replace
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from kit.failure_helpers import WAIT_TIMEOUT_S, LoopRun, MotiveRig, speed, wait_in_lockstep

from adapters.natnet.client import NatNetBodySource, create
from adapters.natnet.config import NatNetConfig
from adapters.natnet.fake_motive import FakeMotiveServer, FakeRigidBody
from adapters.natnet.frame_of_data import PARAM_TRACKED_MODELS_CHANGED
from adapters.natnet.frames import Registration
from adapters.natnet.packets import (
    FrameOfData,
    MessageId,
    ModelDef,
    NatNetVersion,
    RigidBodyData,
    RigidBodyDescription,
    ServerInfo,
    encode_frame_of_data,
    encode_model_def,
    encode_packet,
    encode_server_info,
)
from adapters.natnet.session import FRAME_COUNTER_RESTART_FRAMES, ServerSessions
from adapters.registry import AdapterContext
from apps.motive_feed import world_pose_to_motive
from common.arrays import FloatArray
from daemon.clock import SimulatedClock
from protocol.state import StateMessage

pytestmark = pytest.mark.slow  # UDP sessions fed in lockstep with the loop

EPS = 1e-9
RETRY_S = 0.2  # the adapter's connect_retry_s in the daemon runs: it reconnects soon after a restart
NEW_APP_VERSION = (3, 1, 1, 0)


def motive_pose(position_in_world: FloatArray) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """A position in W (identity orientation) as Motive streams it (Y up, identity registration)."""
    position, quat = world_pose_to_motive(position_in_world, (0.0, 0.0, 0.0, 1.0), Registration())
    return tuple(float(v) for v in position), tuple(float(v) for v in quat)


# == the daemon across a restart =======================================================================


class RestartingMotiveRig(MotiveRig):
    """:class:`MotiveRig` whose Motive can shut down and come back as a new process with other ids.

    After every tick, while the server runs and a client has connected to it, one frame goes out and
    the test waits until the adapter has decoded it: the thorax at id :attr:`thorax_id` along
    :attr:`path`, the other bodies standing where :meth:`restart` put them.
    """

    def __init__(self, server: FakeMotiveServer, run: LoopRun) -> None:
        super().__init__(server, run)
        self.thorax_id = 1
        self.up = True
        self.others_in_world: dict[str, FloatArray] = {}

    def shut_down(self) -> None:
        self.up = False
        self.server.shut_down()

    def restart(self, thorax_id: int, others: dict[int, str], now_s: float) -> None:
        """A new Motive process: the thorax at ``thorax_id``, each other body 0.3 m or more away."""
        bodies = [FakeRigidBody(thorax_id, "thorax")]
        for body_id, name in others.items():
            where = self.path.position_at(now_s) + np.array(OFFSETS_IN_WORLD[name])
            self.others_in_world[name] = where
            position, quat = motive_pose(where)
            bodies.append(FakeRigidBody(body_id, name, position, quat))
        self.server.restart(bodies, app_version=NEW_APP_VERSION)
        self.thorax_id = thorax_id
        self.up = True

    def feed(self, now_s: float) -> None:
        if not self.up:
            return
        source = self.source
        if not self.server.clients or source.binding.body_id is None:
            # The client's reconnect and the new session's handshake (NAT_CONNECT, SERVERINFO,
            # REQUEST_MODELDEF, MODELDEF) go at the pace of the network and of the reader thread's
            # wake-ups (wall clock), which the simulated clock would race past: while they are under
            # way, each tick takes at least its own length of wall time, as on the real clock. (The
            # other tests show that no sample is handed out in between.)
            time.sleep(self.run.dt_s)
            if not self.server.clients:
                return
        position, quat = self._motive_pose(now_s)
        self.server.update_body(self.thorax_id, position_m=position, quat_xyzw=quat)
        before = source.frames_received
        number = self.server.send_frame().frame_number
        wait_in_lockstep(lambda: source.frames_received > before, f"frame {number}")
        self.frames_sent.append((now_s, number))


# The scene of the new process: the thorax's id, and the other bodies by id.
SCENES: dict[str, tuple[int, dict[int, str]]] = {
    "ids_reassigned": (3, {1: "wand", 7: "cane"}),  # the thorax's old id 1 now names the wand
    "thorax_recreated": (5, {2: "wand"}),  # nothing at the old id
}
OFFSETS_IN_WORLD = {"wand": (0.3, 0.0, 0.0), "cane": (0.0, -0.3, 0.1)}


def arm_once_fresh(run: LoopRun, after_s: float, delay_s: float) -> list[float]:
    """Ask to arm ``delay_s`` after the first tick past ``after_s`` whose body source is fresh;
    returns the list that receives the time of that request."""
    asked: list[float] = []

    def watch(now_s: float) -> None:
        if not asked and now_s > after_s and run.states and run.states[-1].sources.body.state == "fresh":
            asked.append(now_s + delay_s)
            run.arm_at(now_s + delay_s)

    run.every_tick.append(watch)
    return asked


def assert_only_the_thorax(run: LoopRun, rig: RestartingMotiveRig, restart_s: float) -> None:
    """Every body pose the daemon used is the thorax's, as sent at the time of its receipt."""
    used = [s for s in run.states if s.body_pose_in_world is not None]
    assert used and used[-1].t > restart_s
    for state in used:
        assert state.body_pose_in_world is not None and state.sources.body.age_s is not None
        position = np.array(state.body_pose_in_world.position)
        for name, where in rig.others_in_world.items():
            if state.t >= restart_s:  # (before, the thorax walked by where they will stand)
                assert np.linalg.norm(position - where) > 0.2, f"the daemon used the {name} at t={state.t}"
        expected = rig.path.position_at(state.t - state.sources.body.age_s)
        np.testing.assert_allclose(position, expected, atol=1e-5, err_msg=f"t={state.t}")


def replies(run: LoopRun) -> list[tuple[float, bool, str | None]]:
    out = []
    for t_s, request in run.requests:
        assert request.reply is not None, f"the command at {t_s} was never answered"
        out.append((t_s, request.reply.accepted, request.reply.reason))
    return out


@pytest.mark.realtime  # the handshake goes at wall pace (a tick's length per tick): re-armed by 3.5 s
@pytest.mark.parametrize("scene", SCENES)
def test_restart_with_other_ids_never_follows_another_body(scene: str) -> None:
    thorax_id, others = SCENES[scene]
    with FakeMotiveServer() as server:
        run = LoopRun.start(MotiveRig.config(server, inputs={"body": {"connect_retry_s": RETRY_S}}))
        with run:
            rig = RestartingMotiveRig(server, run)
            run.arm_at(0.2)
            run.at(1.0, rig.shut_down)  # the last frame of the old process went out at 1.0
            run.arm_at(1.5)  # Motive down: refused
            run.at(2.0, lambda: rig.restart(thorax_id, others, 2.0))
            rearm = arm_once_fresh(run, after_s=2.0, delay_s=0.05)
            run.run(4.0)

            assert rearm and rearm[0] < 3.5, "the thorax was not found again under its new id"
            rearm_s = rearm[0]
            answers = replies(run)
            assert answers[0] == (0.2, True, None)
            assert answers[1][:2] == (1.5, False) and str(answers[1][2]).startswith("body_")
            assert answers[2] == (pytest.approx(rearm_s), True, None)
            # The loss of Motive stopped the arm, and the stop latched until the re-arm.
            assert run.statuses(0.21, 1.0) == ["armed"]
            stopped = run.first(lambda s: s.status == "disarmed", from_s=1.0)
            assert stopped.t < 1.2
            latched = run.between(stopped.t, rearm_s - EPS)
            assert all(s.status == "disarmed" and not any(s.joint_velocity_command) for s in latched)
            # Never another body's pose; the thorax's own, before and after the restart.
            assert_only_the_thorax(run, rig, 2.0)
            source = rig.source
            assert source.binding.body_id == thorax_id
            assert source.server_info is not None and source.server_info.app_version == NEW_APP_VERSION
            # Re-armed, it follows the thorax: the desired point keeps its offset from the body.
            following = run.between(rearm_s + 0.05, 3.99)  # (the run ends with its own stop at 4.0)
            assert len(following) > 100 and all(s.status == "armed" for s in following)
            offsets = [_desired_from_body(s) for s in following]
            np.testing.assert_allclose(offsets, [offsets[0]] * len(offsets), atol=1e-6)
            assert max(speed(s) for s in following) > 0.01


def _desired_from_body(state: StateMessage) -> FloatArray:
    assert state.body_pose_in_world is not None
    return np.array(state.desired_position_in_world) - np.array(state.body_pose_in_world.position)


# == the adapter =======================================================================================

THORAX = FakeRigidBody(1, "thorax", (0.25, 1.5, -0.75))
WAND = FakeRigidBody(2, "wand", (-1.0, 0.5, 2.0))
# After the restart: the thorax is 3, the wand took its old id 1, another body is 7.
REASSIGNED = (replace(THORAX, id=3), replace(WAND, id=1), FakeRigidBody(7, "cane", (2.0, 1.0, 0.0)))


@pytest.fixture
def motive() -> Iterator[FakeMotiveServer]:
    server = FakeMotiveServer().start()
    server.set_body(THORAX)
    server.set_body(WAND)
    yield server
    server.stop()


@pytest.fixture
def clock() -> SimulatedClock:
    return SimulatedClock(100.0)


@pytest.fixture
def open_source(motive: FakeMotiveServer, clock: SimulatedClock) -> Iterator[Callable[..., NatNetBodySource]]:
    sources: list[NatNetBodySource] = []

    def make(**overrides: object) -> NatNetBodySource:
        settings: dict[str, object] = {"rigid_body_name": "thorax", "command_port": motive.command_port}
        settings.update(overrides)
        source = create(NatNetConfig.model_validate(settings), AdapterContext(now_s=clock.now))
        source.open()
        sources.append(source)
        wait_in_lockstep(lambda: source.binding.body_id is not None, "the handshake and the first resolution")
        return source

    yield make
    for source in sources:
        source.close()


def deliver(source: NatNetBodySource, server: FakeMotiveServer, **flags: bool) -> FrameOfData:
    """Send one frame and wait until the adapter has decoded it."""
    before = source.frames_received
    frame = server.send_frame(**flags)
    wait_in_lockstep(lambda: source.frames_received > before, f"frame {frame.frame_number}")
    return frame


def thorax_in_world(body: FakeRigidBody) -> FloatArray:
    x, y, z = body.position_m
    return np.array([x, -z, y], dtype=np.float32).astype(np.float64)


def assert_sample_is(source: NatNetBodySource, frame: FrameOfData, body: FakeRigidBody) -> None:
    sample = source.latest(0.0)
    assert sample is not None and sample.frame_number == frame.frame_number
    np.testing.assert_array_equal(sample.position_in_world, thorax_in_world(body))


def let_it_reconnect(source: NatNetBodySource, server: FakeMotiveServer, clock: SimulatedClock) -> None:
    """Frames stopped for longer than the retry period: the client connects again (to the new process)."""
    clock.advance(source.config.connect_retry_s + 0.01)
    wait_in_lockstep(lambda: bool(server.clients), "the reconnect")


def wait_resolved(source: NatNetBodySource, after_session: int) -> None:
    wait_in_lockstep(
        lambda: source.binding.session > after_session and source.binding.problem != "no_model_def",
        "the model definitions of the new session",
    )


def test_restart_resolves_the_thorax_under_its_new_id(
    motive: FakeMotiveServer, open_source: Callable[..., NatNetBodySource], clock: SimulatedClock
) -> None:
    source = open_source()
    before = deliver(source, motive)
    session, model_requests = source.binding.session, motive.requests[MessageId.REQUEST_MODELDEF]
    motive.restart(REASSIGNED, app_version=NEW_APP_VERSION, natnet_version=NatNetVersion(4, 0))
    let_it_reconnect(source, motive, clock)
    wait_resolved(source, session)
    assert source.binding.body_id == 3
    assert motive.requests[MessageId.REQUEST_MODELDEF] > model_requests
    assert source.natnet_version == NatNetVersion(4, 0)
    held = source.latest(0.0)
    assert held is not None and held.frame_number == before.frame_number  # nothing new yet
    frame = deliver(source, motive)  # frame 1 of the new process, the wand at id 1
    assert frame.frame_number == 1
    assert_sample_is(source, frame, REASSIGNED[0])
    assert source.health(clock.now()) is None


def test_thorax_recreated_under_a_new_id_is_found_without_a_daemon_restart(
    motive: FakeMotiveServer, open_source: Callable[..., NatNetBodySource], clock: SimulatedClock
) -> None:
    source = open_source()
    deliver(source, motive)
    session = source.binding.session
    recreated = replace(THORAX, id=5, position_m=(0.5, 1.0, 0.125))
    motive.restart([recreated])
    let_it_reconnect(source, motive, clock)
    wait_resolved(source, session)
    frame = deliver(source, motive)
    assert_sample_is(source, frame, recreated)
    assert source.health(clock.now()) is None  # not "missing" for ever at the old id


def test_frame_counter_restart_alone_requests_the_model_list(
    motive: FakeMotiveServer, open_source: Callable[..., NatNetBodySource], clock: SimulatedClock
) -> None:
    source = open_source()
    for _ in range(FRAME_COUNTER_RESTART_FRAMES + 2):
        last = deliver(source, motive)
    # A late datagram (a few frames old) is no restart: no new session, no request.
    session, model_requests = source.binding.session, motive.requests[MessageId.REQUEST_MODELDEF]
    late = replace(motive.next_frame(), frame_number=last.frame_number - 3)
    before = source.frames_received
    motive.send_raw(encode_packet(MessageId.FRAMEOFDATA, encode_frame_of_data(late, motive.natnet_version)))
    wait_in_lockstep(lambda: source.frames_received > before, "the late frame")
    assert source.binding.session == session
    # The new process reaches the client without a connect (as multicast frames do): no SERVERINFO,
    # only the frame counter starting again says it is another session.
    connects, received = motive.requests[MessageId.NAT_CONNECT], source.samples_received
    motive.restart(REASSIGNED, forget_clients=False)
    first = deliver(source, motive)
    assert first.frame_number == 1 and source.samples_received == received, "the wand's frame was used"
    assert motive.wait_for_requests(MessageId.REQUEST_MODELDEF, model_requests + 1, WAIT_TIMEOUT_S)
    wait_resolved(source, session)
    assert source.binding.body_id == 3
    assert motive.requests[MessageId.NAT_CONNECT] == connects
    frame = deliver(source, motive)
    assert_sample_is(source, frame, REASSIGNED[0])


def _restart_unicast(source: NatNetBodySource, motive: FakeMotiveServer, clock: SimulatedClock) -> None:
    motive.restart(REASSIGNED)
    let_it_reconnect(source, motive, clock)


def _restart_multicast(source: NatNetBodySource, motive: FakeMotiveServer, clock: SimulatedClock) -> None:
    for _ in range(FRAME_COUNTER_RESTART_FRAMES + 2):
        deliver(source, motive)
    motive.restart(REASSIGNED, forget_clients=False)
    deliver(source, motive)  # its first frame: the only sign of the new process


def _models_changed(source: NatNetBodySource, motive: FakeMotiveServer, clock: SimulatedClock) -> None:
    motive.remove_body(THORAX.id)
    for body in REASSIGNED:
        motive.set_body(body)
    deliver(source, motive, tracked_models_changed=True)


TRIGGERS: dict[str, Callable[[NatNetBodySource, FakeMotiveServer, SimulatedClock], None]] = {
    "restart_and_reconnect": _restart_unicast,
    "frame_counter_restart": _restart_multicast,
    "tracked_models_changed": _models_changed,
}


@pytest.mark.parametrize("trigger", TRIGGERS)
def test_no_sample_between_a_session_change_and_the_model_definitions(
    trigger: str,
    motive: FakeMotiveServer,
    open_source: Callable[..., NatNetBodySource],
    clock: SimulatedClock,
) -> None:
    source = open_source()
    deliver(source, motive)
    session, model_requests = source.binding.session, motive.requests[MessageId.REQUEST_MODELDEF]
    motive.answer_model_requests = False  # the model definitions are late
    TRIGGERS[trigger](source, motive, clock)
    held = source.latest(0.0)
    assert held is not None
    received = source.samples_received
    asked = motive.wait_for_requests(MessageId.REQUEST_MODELDEF, model_requests + 1, WAIT_TIMEOUT_S)
    assert asked, "no model request"
    for _ in range(5):
        deliver(source, motive)  # the wand at the thorax's old id: none of it may be used
        assert source.samples_received == received
        assert source.latest(0.0) is held
        assert source.health(clock.now()) == "no_model_def"
        assert source.binding.body_id is None and source.binding.session > session
    motive.answer_model_requests = True
    clock.advance(source.config.connect_retry_s)  # the client asks again
    wait_resolved(source, session)
    frame = deliver(source, motive)
    assert_sample_is(source, frame, REASSIGNED[0])


def test_a_configured_id_is_used_only_while_it_names_the_same_body(
    motive: FakeMotiveServer, open_source: Callable[..., NatNetBodySource], clock: SimulatedClock
) -> None:
    source = open_source(rigid_body_name=None, rigid_body_id=1)
    deliver(source, motive)
    session = source.binding.session
    motive.restart([THORAX, WAND])  # the same ids again
    let_it_reconnect(source, motive, clock)
    wait_resolved(source, session)
    assert source.binding.body_id == 1
    assert_sample_is(source, deliver(source, motive), THORAX)

    session, received = source.binding.session, source.samples_received
    motive.restart(REASSIGNED)  # id 1 is now the wand
    let_it_reconnect(source, motive, clock)
    wait_resolved(source, session)
    assert source.binding.body_id is None and source.binding.problem == "unknown_body"
    deliver(source, motive)
    assert source.samples_received == received
    assert source.health(clock.now()) == "unknown_body"


def test_a_reconnect_begins_a_session_without_an_id() -> None:
    sessions = ServerSessions(None, "thorax", models_changed_holdoff_s=1.0)
    resolved = sessions.resolve(ModelDef((RigidBodyDescription("thorax", 4),)))
    assert (resolved.session, resolved.body_id) == (1, 4)
    sessions.begin("reconnect")  # the SERVERINFO that answers it may be lost
    assert sessions.binding.session == 2 and sessions.binding.body_id is None
    assert sessions.binding.problem == "no_model_def"


# == every sample is the thorax (datagrams handed over directly) ========================================

VERSION = NatNetVersion(4, 1)
IDENTITY = (0.0, 0.0, 0.0, 1.0)
POSITIONS = {"thorax": (0.25, 1.5, -0.75), "wand": (-1.0, 0.5, 2.0)}
EVENTS = ("frame", "frame", "frame", "model_def", "restart_unicast", "restart_multicast", "models_changed")


class _Motive:
    """What Motive is doing, told to the adapter as datagrams: the true ids, its frame counter."""

    def __init__(self, source: NatNetBodySource, clock: SimulatedClock) -> None:
        self.source, self.clock = source, clock
        self.ids = {"thorax": 1, "wand": 2}
        self.frame_number = 0
        self.models_changed = False
        self.awaiting_model_def = True  # a session began and its model definitions have not arrived

    def send(self, message_id: MessageId, payload: bytes) -> None:
        self.source.handle_datagram(encode_packet(message_id, payload), "127.0.0.1", self.clock.now())

    def server_info(self) -> None:
        self.send(MessageId.SERVERINFO, encode_server_info(ServerInfo("Motive", (3, 1, 0, 0), VERSION)))
        self.awaiting_model_def = True

    def model_def(self) -> None:
        bodies = tuple(RigidBodyDescription(name, body_id) for name, body_id in self.ids.items())
        self.send(MessageId.MODELDEF, encode_model_def(ModelDef(bodies), VERSION))
        self.awaiting_model_def = False

    def frame(self) -> None:
        self.frame_number += 1
        bodies = tuple(
            RigidBodyData(body_id, POSITIONS[name], IDENTITY) for name, body_id in self.ids.items()
        )
        frame = FrameOfData(
            self.frame_number,
            rigid_bodies=bodies,
            precision_timestamp_s=0,
            precision_timestamp_fraction=0,
            params=PARAM_TRACKED_MODELS_CHANGED if self.models_changed else 0,
        )
        if self.models_changed:
            self.awaiting_model_def = True
        self.models_changed = False
        received = self.source.samples_received
        self.send(MessageId.FRAMEOFDATA, encode_frame_of_data(frame, VERSION))
        if self.source.samples_received > received:
            assert not self.awaiting_model_def, "a sample before the session's model definitions"
            sample = self.source.latest(self.clock.now())
            assert sample is not None and sample.frame_number == self.frame_number
            np.testing.assert_array_equal(sample.position_in_world, thorax_in_world(THORAX))
        elif self.awaiting_model_def:
            assert self.source.binding.problem == "no_model_def"


@settings(max_examples=150, deadline=None)
@given(data=st.data())
def test_every_sample_is_the_thorax_whatever_the_sessions(data: Any) -> None:
    clock = SimulatedClock(10.0)
    source = NatNetBodySource(NatNetConfig(rigid_body_name="thorax"), clock.now)
    motive = _Motive(source, clock)
    motive.server_info()
    motive.model_def()
    for event in data.draw(st.lists(st.sampled_from(EVENTS), min_size=1, max_size=40), "events"):
        clock.advance(data.draw(st.floats(0.001, 0.02), "dt"))
        if event == "frame":
            motive.frame()
        elif event == "model_def":
            motive.model_def()
        else:
            if event == "restart_multicast":
                # It had streamed for a while (the client saw its late frames), then a new process.
                motive.frame_number = max(motive.frame_number, 2 * FRAME_COUNTER_RESTART_FRAMES)
                motive.frame()
            elif event == "models_changed":
                clock.advance(source.config.connect_retry_s)  # asset edits are human-paced
            thorax_id, wand_id = data.draw(st.permutations([1, 2, 3, 7]), "ids")[:2]
            motive.ids = {"thorax": thorax_id, "wand": wand_id}
            if event == "models_changed":
                motive.models_changed = True
            else:
                motive.frame_number = 0
                if event == "restart_unicast":
                    motive.server_info()
                else:  # its first frame (the client hears it) is the only sign of the new process
                    motive.awaiting_model_def = True
                    motive.frame()
