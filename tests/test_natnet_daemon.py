"""The daemon fed by a fake Motive server over real UDP on 127.0.0.1, end to end, on the real clock.

- The thorax poses Motive sends (Y up) come out of ``bodylink/state`` (over a real Zenoh session)
  converted to W, once the body guard has acquired the stream (``safety.reacquire_frames``
  consecutive frames, each within the jump thresholds of the one before): exactly for the identity
  registration (the quaternion normalised in float64), to float64 rounding of the float32 wire
  values for a non-identity ``motive_in_world``; NatNet 3.1 and 4.1.
- A body-mode trial completes with a simulated operator standing in the Motive volume: its thorax
  streamed through the fake server (:class:`apps.motive_feed.OperatorMotiveFeed`),
  watching the daemon's state over Zenoh as a headset wearer would; the daemon starts disarmed,
  is armed by the simulated participant, never stops for the body during the trial and ends the run
  with a controlled stop.
"""

from __future__ import annotations

import asyncio
import math
import threading
import time
from collections.abc import Callable, Coroutine, Iterator
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from kit.failure_helpers import natnet_body_config
from kit.realtime import REAL_CLOCK_BODY_AGE_LIMITS, REAL_CLOCK_WATCHDOG_TIMEOUT_S, wait_until
from kit.zenoh_loopback import hermetic_config, loopback_endpoint

from adapters.natnet.client import NatNetBodySource
from adapters.natnet.config import NatNetConfig
from adapters.natnet.fake_motive import FakeMotiveServer, FakeRigidBody
from adapters.natnet.frames import ROTATION_YUP_TO_ZUP, Registration, motive_pose_in_world
from adapters.natnet.packets import NatNetVersion
from apps.motive_feed import OperatorMotiveFeed, world_pose_to_motive
from apps.participant.operator import SimulatedOperator
from common.rotations import quat_normalized, quat_to_matrix
from daemon.clock import MonotonicClock
from daemon.config.models import Config
from daemon.runtime import Daemon
from protocol.keys import Keys
from protocol.state import StateMessage, decode_state

pytestmark = [pytest.mark.slow, pytest.mark.realtime]  # a trial over UDP

zenoh = pytest.importorskip("zenoh")

VERSIONS = (NatNetVersion(3, 1), NatNetVersion(4, 1))
TIMEOUT_S = 5.0
# These runs are on the real clock, in Python, next to a fake Motive and a Zenoh peer: the relaxed
# body age limits and watchdog of kit.realtime (what is tested here is the path over UDP).

# A registration that exercises every part: a turn about W's z and a tilt, and an offset.
_TURN = quat_normalized([0.05, -0.08, math.sin(math.radians(20.0)), math.cos(math.radians(20.0))])
REGISTRATIONS: dict[str, dict[str, Any]] = {
    "identity": {},
    "registered": {
        "position_m": (1.25, -0.5, 0.125),
        "quat_xyzw": tuple(float(v) for v in _TURN),
    },
}


def _f32(values: Any) -> tuple[float, ...]:
    """Values as they survive NatNet's float32 wire format."""
    return tuple(float(v) for v in np.asarray(values, dtype=np.float32))


def _quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of two (x, y, z, w) quaternions."""
    (ax, ay, az, aw), (bx, by, bz, bw) = a, b
    return np.array(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ]
    )


def _thorax_poses_yup(count: int, seed: int) -> list[tuple[tuple[float, ...], tuple[float, ...]]]:
    """Distinct thorax poses in Motive's Y-up frame (chest height 1.0-1.6 m), float32-exact.

    A walk a person could make between frames: each pose 1-3 cm and 3-15 deg from the one before,
    well inside the guard's jump thresholds (a marker swap would be rejected), and in the same
    quaternion hemisphere (the guard keeps the sign continuous).
    """
    rng = np.random.default_rng(seed)
    position = np.array([rng.uniform(-2.0, 2.0), rng.uniform(1.2, 1.4), rng.uniform(-2.0, 2.0)])
    quat = rng.normal(size=4)
    quat = quat / np.linalg.norm(quat)
    poses = []
    for _ in range(count):
        poses.append((_f32(position), _f32(quat)))
        direction = rng.normal(size=3)
        position = position + direction / np.linalg.norm(direction) * rng.uniform(0.01, 0.03)
        axis = rng.normal(size=3)
        half_angle = math.radians(rng.uniform(3.0, 15.0)) / 2.0
        turn = np.concatenate([axis / np.linalg.norm(axis) * math.sin(half_angle), [math.cos(half_angle)]])
        quat = _quat_multiply(turn, quat)
        quat = quat / np.linalg.norm(quat)
    return poses


def _normalised(quat_xyzw: tuple[float, ...]) -> tuple[float, ...]:
    """What the body guard does to an accepted quaternion: divide by its float64 norm."""
    quat = np.array(quat_xyzw, dtype=np.float64)
    return tuple(float(v) for v in quat / float(np.linalg.norm(quat)))


def _run_async(coroutine: Coroutine[Any, Any, Any]) -> Any:
    """Like ``bodylink run``: uvloop when available."""
    try:
        import uvloop
    except ImportError:
        return asyncio.run(coroutine)
    return uvloop.run(coroutine)


def _daemon_config(
    command_port: int,
    zenoh_endpoint: str | None,
    *,
    task: dict[str, Any],
    registration: dict[str, Any],
    arm_after_s: float | None = 0.3,
) -> Config:
    return Config.model_validate(
        {
            "simulated_operator": {"arm_after_s": arm_after_s},
            "control": {"mode": "body"},
            "inputs": {
                "body": {**natnet_body_config(command_port), "motive_in_world": registration},
                "joystick": {"kind": "simulated"},
                "body_age_limits": REAL_CLOCK_BODY_AGE_LIMITS,
            },
            "safety": {"watchdog_timeout_s": REAL_CLOCK_WATCHDOG_TIMEOUT_S},
            "task": task,
            "zenoh": (
                {"enabled": False}
                if zenoh_endpoint is None
                else {"enabled": True, "listen": [zenoh_endpoint], "multicast_scouting": False}
            ),
        }
    )


class StateRecorder:
    """Every ``<prefix>/state`` message a second, real Zenoh session receives."""

    def __init__(self, session: Any, keys: Keys) -> None:
        self._session = session
        self._lock = threading.Lock()
        self._states: list[StateMessage] = []
        self.callbacks: list[Callable[[bytes], None]] = []
        self._subscriber = session.declare_subscriber(keys.state, self._on_sample)

    def _on_sample(self, sample: Any) -> None:
        payload = sample.payload.to_bytes()
        with self._lock:
            self._states.append(decode_state(payload))
        for callback in self.callbacks:
            callback(payload)

    @property
    def states(self) -> list[StateMessage]:
        with self._lock:
            return list(self._states)

    def connected(self) -> bool:
        """Whether the session has a peer (the daemon's)."""
        return any(True for _ in self._session.info.peers_zid())

    def newest_seq(self) -> int:
        with self._lock:
            return self._states[-1].seq if self._states else -1


@pytest.fixture
def zenoh_link() -> Iterator[tuple[str, Callable[[Keys], StateRecorder]]]:
    """A free loopback endpoint for the daemon, and a subscriber session that connects to it."""
    endpoint = loopback_endpoint()
    sessions: list[Any] = []

    def subscribe(keys: Keys) -> StateRecorder:
        session = zenoh.open(hermetic_config(connect=[endpoint]))
        sessions.append(session)
        return StateRecorder(session, keys)

    yield endpoint, subscribe
    for session in sessions:
        session.close()


def _body_source(daemon: Daemon) -> NatNetBodySource:
    body = daemon.pipeline.inputs.body  # type: ignore[attr-defined]
    assert isinstance(body, NatNetBodySource)
    return body


async def _poll(condition: Callable[[], bool], what: str, timeout_s: float = TIMEOUT_S) -> None:
    """Yield to the daemon loop until ``condition`` holds; fail naming ``what`` after ``timeout_s``."""
    deadline_s = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline_s:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        await asyncio.sleep(0.002)


# -- the inverse the feed applies ----------------------------------------------------------------

_unit = st.floats(-1.0, 1.0, allow_nan=False)
_coordinate = st.floats(-5.0, 5.0, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(
    position=st.tuples(_coordinate, _coordinate, _coordinate),
    quat=st.tuples(_unit, _unit, _unit, _unit).filter(lambda q: math.hypot(*q) > 0.1),
    offset=st.tuples(_coordinate, _coordinate, _coordinate),
    registration_quat=st.tuples(_unit, _unit, _unit, _unit).filter(lambda q: math.hypot(*q) > 0.1),
)
def test_feed_inverts_the_adapter_conversion(
    position: tuple[float, float, float],
    quat: tuple[float, float, float, float],
    offset: tuple[float, float, float],
    registration_quat: tuple[float, float, float, float],
) -> None:
    registration = Registration(offset, registration_quat)
    quat_in_world = quat_normalized(quat)
    position_yup, quat_yup = world_pose_to_motive(position, quat_in_world, registration)
    back_position, back_quat = motive_pose_in_world(position_yup, quat_yup, registration)
    np.testing.assert_allclose(back_position, position, atol=1e-9)
    np.testing.assert_allclose(back_quat, quat_in_world, atol=1e-9)
    # Through the float32 wire: the error stays at float32 resolution of a room-sized pose.
    back_position, back_quat = motive_pose_in_world(_f32(position_yup), _f32(quat_yup), registration)
    np.testing.assert_allclose(back_position, position, atol=2e-6)
    np.testing.assert_allclose(back_quat, quat_in_world, atol=2e-7)


def test_feed_inverse_of_the_identity_is_exact_and_y_up() -> None:
    position_yup, quat_yup = world_pose_to_motive((1.5, -0.25, 1.25), (0.0, 0.0, 0.6, 0.8), Registration())
    # W's z (up) is Motive's y; W's y is Motive's -z; a turn about W's z is a turn about Motive's y.
    assert position_yup.tolist() == [1.5, 1.25, 0.25]
    assert quat_yup.tolist() == [0.0, 0.6, 0.0, 0.8]


# -- pose reproduction -----------------------------------------------------------------------------


@pytest.mark.parametrize("registration_name", sorted(REGISTRATIONS))
@pytest.mark.parametrize("version", VERSIONS, ids=str)
def test_sent_thorax_poses_reach_the_state(
    version: NatNetVersion,
    registration_name: str,
    zenoh_link: tuple[str, Callable[[Keys], StateRecorder]],
) -> None:
    endpoint, subscribe = zenoh_link
    registration = REGISTRATIONS[registration_name]
    poses_yup = _thorax_poses_yup(6, seed=len(registration_name) + version.major)
    with FakeMotiveServer(version) as server:
        server.set_body(FakeRigidBody(1, "thorax", tracking_valid=False))
        server.set_body(FakeRigidBody(2, "wand", (0.5, 1.0, 0.5)))  # a second body, never chosen
        # Nobody arms: the poses are shown whatever the status, and a stop for a stale body (the
        # real clock between two poses) would make the guard re-acquire the stream.
        config = _daemon_config(
            server.command_port,
            endpoint,
            task={"enabled": False},
            registration=registration,
            arm_after_s=None,
        )
        with Daemon(config, MonotonicClock(config.loop.spin_s)) as daemon:
            recorder = subscribe(daemon.keys)
            source = _body_source(daemon)
            pipeline = daemon.pipeline

            async def send_and_use(position: tuple[float, ...], quat: tuple[float, ...]) -> int:
                """Send one frame and wait until a tick has read it; return its frame number."""
                server.update_body(1, position_m=position, quat_xyzw=quat, tracking_valid=True)
                frame_number = server.send_frame().frame_number

                def arrived() -> bool:
                    sample = source.latest(0.0)
                    return sample is not None and sample.frame_number == frame_number

                await _poll(arrived, f"frame {frame_number} at the adapter")
                # The loop and this coroutine share the event loop: the next tick reads this frame.
                read_by = pipeline.tick + 1
                await _poll(lambda: pipeline.tick >= read_by, f"a tick after frame {frame_number}")
                return frame_number

            async def drive() -> None:
                try:
                    await _poll(lambda: source.model_def is not None, "the NatNet handshake")
                    await _poll(lambda: recorder.newest_seq() >= 0, "the first state over Zenoh")
                    frames = Config().safety.reacquire_frames
                    # The first pose, held for the acquisition run: the guard uses nothing before.
                    for _ in range(frames - 1):
                        await send_and_use(*poses_yup[0])
                        assert pipeline.last_state is not None
                        assert pipeline.last_state.body_pose_in_world is None
                        assert pipeline.last_state.sources.body.state == "acquiring"
                    for position, quat in poses_yup:
                        frame_number = await send_and_use(position, quat)
                        state = pipeline.last_state
                        assert state is not None and state.sources.body.state == "fresh"
                        assert state.sources.body.frame_number == frame_number, "each pose is used"
                        assert state.status == "disarmed" and not any(state.joint_velocity_command)
                    last_tick = pipeline.tick
                    await _poll(lambda: recorder.newest_seq() >= last_tick - 1, "the last states over Zenoh")
                finally:
                    daemon.request_stop()

            async def main() -> None:
                await asyncio.gather(daemon.run(duration_s=15.0), drive())

            _run_async(main())
            assert source.packets_dropped == 0
            final = pipeline.last_state
            assert final is not None and final.sources.body.dropped == 0, "the guard rejected no frame"

    seen = [state.body_pose_in_world for state in recorder.states if state.body_pose_in_world is not None]
    distinct = [pose for i, pose in enumerate(seen) if i == 0 or pose != seen[i - 1]]
    assert len(distinct) == len(poses_yup), "every sent pose, each once, in order"
    reg = Registration(**registration)
    for (position_yup, quat_yup), shown in zip(poses_yup, distinct, strict=True):
        x, y, z = position_yup
        qx, qy, qz, qw = quat_yup
        if registration_name == "identity":
            # Motive's Y up -> W's Z up, component for component: exact through UDP and JSON.
            assert shown.position == (x, -z, y)
            assert shown.quat_xyzw == _normalised((qx, -qz, qy, qw))
            np.testing.assert_allclose(shown.quat_xyzw, (qx, -qz, qy, qw), rtol=0.0, atol=1e-7)
        else:
            # Independently of the adapter's quaternion code: rotation matrices.
            rotation_zup = ROTATION_YUP_TO_ZUP @ quat_to_matrix(quat_yup) @ ROTATION_YUP_TO_ZUP.T
            np.testing.assert_allclose(
                shown.position,
                reg.rotation @ (ROTATION_YUP_TO_ZUP @ position_yup) + reg.position_m,
                atol=1e-9,
            )
            np.testing.assert_allclose(
                quat_to_matrix(shown.quat_xyzw), reg.rotation @ rotation_zup, atol=1e-9
            )


# -- a body-mode trial over UDP --------------------------------------------------------------------


def test_body_mode_trial_over_udp(zenoh_link: tuple[str, Callable[[Keys], StateRecorder]]) -> None:
    endpoint, subscribe = zenoh_link
    registration = REGISTRATIONS["registered"]
    # 2 targets, a sphere point then the center, on a sphere and a dwell smaller than the paper's: the
    # path over UDP is what is tested, and the trial ends the run.
    task = {"enabled": True, "sphere_targets": 1, "sphere_radius_m": 0.05, "dwell_s": 0.5}
    with FakeMotiveServer(NatNetVersion(4, 1)) as server:
        config = _daemon_config(server.command_port, endpoint, task=task, registration=registration)
        clock = MonotonicClock(config.loop.spin_s)
        natnet_config = config.inputs.body
        assert isinstance(natnet_config, NatNetConfig)
        # The participant is ours, not the daemon's: the daemon's simulated joystick has its own
        # operator (idle in body mode; it only asks to arm, through the daemon's command queue), and
        # the body slot is natnet, so only this one moves the link.
        operator = SimulatedOperator(config.simulated_operator, config.inputs.joystick_mapping)
        feed = OperatorMotiveFeed.for_config(operator, server, clock.now, natnet_config, rate_hz=240.0)
        with Daemon(config, clock) as daemon:
            shown: list[StateMessage] = []  # every state, in process (the Zenoh stream may drop some)
            daemon.pipeline.displays.append(shown.append)
            recorder = subscribe(daemon.keys)
            # The participant sees what a headset sees: bodylink/state over Zenoh.
            recorder.callbacks.append(feed.observe_payload)
            source = _body_source(daemon)
            wait_until(lambda: source.model_def is not None, "the NatNet handshake")
            wait_until(recorder.connected, "the subscriber session to reach the daemon's")
            pose_errors: list[tuple[float, float]] = []

            def compare_with_operator(now_s: float) -> None:
                # Every 10th tick: the pose the daemon uses vs. the one the operator stood in.
                sample = source.latest(now_s)
                if daemon.pipeline.tick % 10 or sample is None or sample.frame_number is None:
                    return
                sent = feed.pose_sent_in_world(sample.frame_number)
                if sent is not None:
                    rotation_error = quat_to_matrix(sample.quat_xyzw) - quat_to_matrix(sent[1])
                    pose_errors.append(
                        (
                            float(np.max(np.abs(sample.position_in_world - sent[0]))),
                            float(np.max(np.abs(rotation_error))),
                        )
                    )

            with feed:
                started_s = time.monotonic()
                # The trial ends the run (about 6 s here); the duration only bounds a machine so loaded
                # that the participant's feed and the loop share too little CPU to finish it.
                _run_async(daemon.run(duration_s=60.0, until_trial_done=True, on_tick=compare_with_operator))
                elapsed_s = time.monotonic() - started_s
            trial = daemon.pipeline.trial
            assert trial is not None
            results = trial.results + trial.unreached(clock.now())
            counters = source.counters()

    assert feed.error is None
    assert feed.states_seen > 0 and feed.states_malformed == 0
    # Where the operator stood is where the daemon saw it, to the float32 wire's resolution.
    assert len(pose_errors) > 30  # every 10th tick of a trial of some seconds (fewer on a loaded machine)
    assert max(position for position, _ in pose_errors) < 5e-6
    assert max(rotation for _, rotation in pose_errors) < 1e-6
    assert trial.done, [(r.index, r.reached) for r in results]
    assert [r.reached for r in results] == [True, True]
    for result in results:
        completion_s = result.completion_time_s
        assert completion_s is not None and 1.0 <= completion_s <= 20.0, result
    # The poses really came over UDP, at about the stream's rate, none refused.
    assert feed.frames_tracked > 0.8 * 240.0 * elapsed_s - 240.0
    assert counters["frames_received"] >= 0.95 * feed.frames_sent
    assert counters["packets_dropped"] == 0
    # Disarmed and still until the participant armed; then the body pose never went stale (no stop
    # before the trial was done: a body loss would have latched the daemon); then the run's stop.
    statuses = [state.status for state in shown]
    order = [status for i, status in enumerate(statuses) if i == 0 or status != statuses[i - 1]]
    # (A stop whose ramp ends within its first tick, the arm nearly still on the last target, shows
    # no "stopping" state: both orders are the run's own stop.)
    assert order in (["disarmed", "armed", "stopping", "disarmed"], ["disarmed", "armed", "disarmed"]), order
    first_armed = statuses.index("armed")
    assert all(not any(state.joint_velocity_command) for state in shown[:first_armed])
    armed = [state for state in shown if state.status == "armed"]
    assert all(
        state.body_pose_in_world is not None and state.sources.body.state == "fresh" for state in armed
    )
    assert all(state.stop_reason == "run_ended" for state in shown[first_armed:] if state.status != "armed")
    assert not any(shown[-1].joint_velocity_command)
    # The trial was built around the effector at the first arm (its last target is that centre).
    np.testing.assert_allclose(
        trial.targets_in_world[-1], shown[first_armed].effector_position_in_world, atol=1e-12
    )
    assert len(recorder.states) >= 0.9 * len(shown)
