"""Shared fakes for the failure-mode tests (tests/test_failure_modes_*.py).

- :class:`ScriptedBody` / :class:`ScriptedJoystick`: wrap a real source (the simulated operator's)
  and let a test corrupt, freeze or replace what the loop reads from it at a chosen moment.
- :class:`LoopRun`: a loopback daemon on a :class:`SimulatedClock`, run as the real loop
  (``Daemon.run`` with an ``on_tick`` callback) with actions scheduled at chosen daemon times; its
  robot is a :class:`kit.robot_tap.RobotTap` and its sources may be wrapped, all by injection
  (``Daemon(create_adapter=...)``), never by replacing what the pipeline was built with.
- :class:`MotiveRig`, :class:`HeadsetRig`, :class:`BridgeRig`: the body source is a real adapter
  (NatNet over UDP, the HoloLens subscriber over Zenoh, the bridged input over Zenoh) fed by its
  real-protocol fake in lockstep with the loop: after every tick the fake sends one frame of a
  thorax moving along a :class:`ThoraxPath` and waits (bounded, wall clock) until the adapter has it,
  so every sample is stamped with that tick's daemon time.
- :func:`setter` (an action that sets an attribute), :func:`speed` (of a tick's command).
"""

from __future__ import annotations

import asyncio
import copy
import functools
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from adapters import registry
from adapters.base import JoystickSample, PoseSample
from adapters.natnet.fake_motive import FakeMotiveServer, FakeRigidBody
from adapters.natnet.frames import Registration
from apps.motive_feed import world_pose_to_motive
from common.arrays import FloatArray
from daemon.clock import SimulatedClock
from daemon.commands.queue import CommandRequest
from daemon.config.models import Config
from daemon.runtime import Daemon
from daemon.sense.input_frame import LiveInputs
from protocol.state import StateMessage

from .realtime import wait_until
from .robot_tap import CreateAdapter, RobotTap, tapping


def deep_merge(base: dict[str, Any], overrides: dict[str, Any]) -> dict[str, Any]:
    """``base`` with ``overrides`` merged in, section by section (neither is modified)."""
    merged = copy.deepcopy(base)
    for key, value in overrides.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key] = deep_merge(merged[key], value)
        else:
            merged[key] = copy.deepcopy(value)
    return merged


def loopback_config(mode: str, **overrides: Any) -> Config:
    """The loopback daemon without Zenoh, in ``mode``; the test arms it (the participant never does)."""
    base: dict[str, Any] = {
        "zenoh": {"enabled": False},
        "control": {"mode": mode},
        "simulated_operator": {"arm_after_s": None},
    }
    return Config.model_validate(deep_merge(base, overrides))


# -- scripted input sources -------------------------------------------------------------------------

PoseEdit = Callable[[PoseSample, float], PoseSample | None]
JoystickEdit = Callable[[JoystickSample, float], JoystickSample | None]


class _ScriptedSource:
    """An input source that passes ``inner``'s samples through, unless the test says otherwise.

    Attributes:
        edit: applied to every new sample while set: returns the sample the loop gets (a corrupted
            copy, say) or None (the sample never arrives). The inner source still advances.
        frozen: the loop keeps getting the same last sample object (nothing new arrives: a paused
            Motive, a network down); its age grows on the daemon clock.
        health_reason: what ``health()`` reports (None: healthy).
    """

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.edit: Callable[[Any, float], Any] | None = None
        self.frozen = False
        self.health_reason: str | None = None
        self._last: Any = None

    def open(self) -> None:
        self.inner.open()

    def close(self) -> None:
        self.inner.close()

    def _adjust(self, sample: Any) -> Any:
        """The subclass's own change to a new sample before ``edit`` (none here)."""
        return sample

    def latest(self, now_s: float) -> Any:
        sample = self.inner.latest(now_s)
        if self.frozen or sample is None:
            return self._last
        sample = self._adjust(sample)
        if self.edit is not None:
            sample = self.edit(sample, now_s)
            if sample is None:
                return self._last
        self._last = sample
        return sample

    def health(self, now_s: float) -> str | None:
        return self.health_reason


class ScriptedBody(_ScriptedSource):
    """A body source (see :class:`_ScriptedSource`); ``edit`` is a :data:`PoseEdit`."""


class ScriptedJoystick(_ScriptedSource):
    """A joystick source like :class:`ScriptedBody`, with a ``health_reason`` such as ``unplugged``.

    ``edit`` is a :data:`JoystickEdit`; ``override`` (a deflection) replaces the inner source's
    value while set, so a test can hold the stick deflected, let it go to rest, or keep a non-zero
    value coming (refreshed every tick).
    """

    def __init__(self, inner: Any) -> None:
        super().__init__(inner)
        self.override: tuple[float, float, float] | None = None

    def _adjust(self, sample: Any) -> Any:
        if self.override is None:
            return sample
        return replace(sample, deflection=np.array(self.override, dtype=np.float64))


def wrapping(
    body: Callable[[Any], Any] | None = None,
    joystick: Callable[[Any], Any] | None = None,
    create_adapter: CreateAdapter = registry.create,
) -> CreateAdapter:
    """A ``create_adapter`` for :class:`Daemon` that wraps the source built for a slot (by
    ``create_adapter``) in ``body(source)`` / ``joystick(source)``: the daemon opens, reads and
    closes the wrapper, which forwards to the source."""
    wraps = {"body": body, "joystick": joystick}

    def create(slot: str, slot_config: Any, context: registry.AdapterContext) -> Any:
        adapter = create_adapter(slot, slot_config, context)
        wrap = wraps.get(slot)
        return adapter if wrap is None else wrap(adapter)

    return create


# -- running the real loop ------------------------------------------------------------------------


@dataclass
class LoopRun:
    """A daemon on a simulated clock, run as the real loop with actions at chosen daemon times.

    Attributes:
        daemon: the daemon (entered; :meth:`close` closes it).
        tap: the robot tap (the daemon's robot slot, built by injection).
        states: every state message of the run, in order.
        actions: ``(t_s, action)`` pairs not yet done; each runs once, from the first tick at or
            after ``t_s`` (in ``on_tick``, i.e. after that tick's step).
        every_tick: callbacks run after every step (with the tick's time), before the actions.
        requests: ``(t_s, request)`` of every command submitted with :meth:`command_at`.
    """

    daemon: Daemon
    tap: RobotTap
    states: list[StateMessage] = field(default_factory=list)
    actions: list[tuple[float, Callable[[], object]]] = field(default_factory=list)
    every_tick: list[Callable[[float], object]] = field(default_factory=list)
    requests: list[tuple[float, CommandRequest]] = field(default_factory=list)

    @classmethod
    def start(
        cls,
        config: Config,
        start_s: float = 0.0,
        *,
        body: Callable[[Any], Any] | None = None,
        joystick: Callable[[Any], Any] | None = None,
        create_adapter: CreateAdapter = registry.create,
    ) -> LoopRun:
        """Build the daemon on a :class:`SimulatedClock` at ``start_s`` [s].

        Args:
            config: the daemon's configuration.
            start_s: the clock's start [s].
            body / joystick: wraps the source built for that slot (``ScriptedBody``, say): the
                pipeline reads the wrapper (see :attr:`body`, :attr:`joystick`).
            create_adapter: builds each slot before the wrapping (``registry.create``).
        """
        taps: list[RobotTap] = []
        create = wrapping(body=body, joystick=joystick, create_adapter=create_adapter)
        daemon = Daemon(config, SimulatedClock(start_s), create_adapter=tapping(taps, create))
        tap = taps[0]
        # A start never resumes a motion: the daemon stops the arm once while it is built. Checked
        # here, then left out of the run's record, which starts with the loop.
        assert tap.stop_times() == [start_s] and not tap.commands, tap.events
        tap.forget()
        run = cls(daemon, tap)
        daemon.pipeline.displays.append(run.states.append)
        return run

    def close(self) -> None:
        self.daemon.close()

    def __enter__(self) -> LoopRun:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def pipeline(self) -> Any:
        return self.daemon.pipeline

    @property
    def body(self) -> Any:
        """The body source the pipeline reads (the wrapper given to :meth:`start`, if any)."""
        return self._live_inputs().body

    @property
    def joystick(self) -> Any:
        """The joystick source the pipeline reads (the wrapper given to :meth:`start`, if any)."""
        return self._live_inputs().joystick

    def _live_inputs(self) -> LiveInputs:
        inputs = self.daemon.pipeline.inputs
        assert isinstance(inputs, LiveInputs)  # what the daemon builds
        return inputs

    @property
    def dt_s(self) -> float:
        return 1.0 / self.daemon.config.loop.rate_hz

    def at(self, t_s: float, action: Callable[[], object]) -> None:
        """Do ``action`` after the first tick at or after daemon time ``t_s`` [s]."""
        self.actions.append((t_s, action))
        self.actions.sort(key=lambda item: item[0])

    def command_at(self, t_s: float, name: str) -> None:
        """Submit operator command ``name`` at ``t_s`` [s]; the request (and its reply, set by the
        next tick) is kept in :attr:`requests`."""
        self.at(t_s, lambda: self.requests.append((t_s, self.pipeline.commands.submit(name, None, "test"))))

    def arm_at(self, t_s: float) -> None:
        """Ask to arm at ``t_s`` [s] (see :meth:`command_at`)."""
        self.command_at(t_s, "arm")

    def _on_tick(self, now_s: float) -> None:
        for callback in self.every_tick:
            callback(now_s)
        while self.actions and self.actions[0][0] <= now_s + 1e-9:
            _, action = self.actions.pop(0)
            action()

    def run(self, duration_s: float) -> None:
        """Run the loop for ``duration_s`` [s] of daemon time (then it ends with its own stop)."""
        asyncio.run(self.daemon.run(duration_s=duration_s, on_tick=self._on_tick))

    # -- reading the run -----------------------------------------------------------------------------

    def between(self, from_s: float, until_s: float = np.inf) -> list[StateMessage]:
        return [s for s in self.states if from_s <= s.t <= until_s]

    def first(self, predicate: Callable[[StateMessage], bool], from_s: float = -np.inf) -> StateMessage:
        """The first state at or after ``from_s`` that satisfies ``predicate``; fails if none."""
        for state in self.states:
            if state.t >= from_s and predicate(state):
                return state
        raise AssertionError(f"no state after t={from_s} satisfies the condition")

    def statuses(self, from_s: float = -np.inf, until_s: float = np.inf) -> list[str]:
        """The statuses in [from_s, until_s], consecutive repeats merged."""
        merged: list[str] = []
        for state in self.between(from_s, until_s):
            if not merged or merged[-1] != state.status:
                merged.append(state.status)
        return merged


def setter(target: object, name: str, value: object) -> Callable[[], None]:
    """An action for :meth:`LoopRun.at`: set ``target.name = value`` then."""

    def action() -> None:
        setattr(target, name, value)

    return action


def edit_once(edit: Callable[[PoseSample], PoseSample]) -> Callable[[PoseSample, float], PoseSample]:
    """An edit for a scripted body (its ``edit`` hook) that changes the next sample only."""
    done: list[bool] = []

    def apply(sample: PoseSample, now_s: float) -> PoseSample:
        if done:
            return sample
        done.append(True)
        return edit(sample)

    return apply


def speed(state: StateMessage) -> float:
    """Largest joint speed command of a tick [rad/s]."""
    return float(np.max(np.abs(state.joint_velocity_command)))


# -- real adapters fed in lockstep ----------------------------------------------------------------

# A hang guard, not a deadline: the loop is on the simulated clock and waits for every frame, so a
# slow delivery only lengthens the run; the bound is reached only by a frame that never comes
# (a broken adapter or rig). So the rig tests run beside other tests, not in the realtime pass.
WAIT_TIMEOUT_S = 10.0
LOCKSTEP_POLL_S = 0.0002  # the loop waits for every frame: a coarse poll would pace the run
# :func:`kit.realtime.wait_until` as the rigs wait: every tick, briefly, polling finely.
wait_in_lockstep = functools.partial(wait_until, timeout_s=WAIT_TIMEOUT_S, poll_s=LOCKSTEP_POLL_S)


@dataclass
class ThoraxPath:
    """A thorax that stands still, then walks at a constant velocity (identity orientation in W).

    Attributes:
        start_in_world: position at rest [m].
        velocity_in_world_m_s: velocity from ``move_from_s`` on [m/s].
        move_from_s: daemon time at which it starts to move [s].
        offset_in_world: added to every position (a marker swap, a world that moved) [m].
    """

    start_in_world: FloatArray
    velocity_in_world_m_s: FloatArray = field(default_factory=lambda: np.array([-0.08, 0.05, 0.0]))
    move_from_s: float = 0.3
    offset_in_world: FloatArray = field(default_factory=lambda: np.zeros(3))

    @classmethod
    def in_front_of(cls, daemon: Daemon) -> ThoraxPath:
        """A thorax 0.6 m in front of and 0.2 m above the arm's effector at its start pose."""
        model = daemon.model
        effector = model.effector_pose_and_jacobian(model.start_joint_positions_rad)[0].position
        return cls(np.asarray(effector, dtype=np.float64) + np.array([0.6, 0.0, 0.2]))

    def position_at(self, t_s: float) -> FloatArray:
        moving_s = max(0.0, t_s - self.move_from_s)
        return np.asarray(self.start_in_world + self.velocity_in_world_m_s * moving_s + self.offset_in_world)


def natnet_body_config(command_port: int) -> dict[str, Any]:
    """``inputs.body`` for the NatNet adapter talking to a fake Motive on 127.0.0.1 (unicast)."""
    return {
        "kind": "natnet",
        "server_address": "127.0.0.1",
        "local_address": "127.0.0.1",
        "command_port": command_port,
        "use_multicast": False,
        "rigid_body_name": "thorax",
    }


class MotiveRig:
    """A body-mode daemon whose body is the NatNet adapter, fed by a :class:`FakeMotiveServer`.

    After every tick the server streams one frame with the thorax as :attr:`path` says, unless the
    test changed the scene: :attr:`streaming` False (Motive paused, network down),
    :attr:`tracking_valid` False (occluded), :attr:`in_frame` False (left out of the frame),
    :attr:`position_override` (e.g. NaN), :attr:`garbage` (datagrams sent after the frame, once),
    :attr:`before_frame` (datagrams sent before it, once).
    """

    def __init__(self, server: FakeMotiveServer, run: LoopRun) -> None:
        self.server = server
        self.run = run
        self.source: Any = run.pipeline.inputs.body
        self.path = ThoraxPath.in_front_of(run.daemon)
        self.streaming = True
        self.tracking_valid = True
        self.in_frame = True
        self.position_override: tuple[float, float, float] | None = None
        self.garbage: list[bytes] = []
        self.before_frame: list[bytes] = []
        self.frames_sent: list[tuple[float, int]] = []  # (daemon time, frame number) of valid frames
        wait_in_lockstep(
            lambda: (
                self.source.model_def is not None
                and "thorax" in self.source.model_def.rigid_body_ids_by_name()
            ),
            "the NatNet handshake (the server must have the thorax before the daemon starts)",
        )
        run.every_tick.append(self.feed)

    @classmethod
    def config(cls, server: FakeMotiveServer, **overrides: Any) -> Config:
        """The daemon's config; also puts the thorax (id 1) into the server's scene."""
        server.set_body(FakeRigidBody(1, "thorax"))
        base: dict[str, Any] = {
            "task": {"enabled": False},
            "inputs": {"body": natnet_body_config(server.command_port)},
        }
        return loopback_config("body", **deep_merge(base, overrides))

    def _motive_pose(self, now_s: float) -> tuple[tuple[float, ...], tuple[float, ...]]:
        position, quat = world_pose_to_motive(
            self.path.position_at(now_s), (0.0, 0.0, 0.0, 1.0), Registration()
        )
        return tuple(float(v) for v in position), tuple(float(v) for v in quat)

    def feed(self, now_s: float) -> None:
        source = self.source
        dropped_before = source.packets_dropped
        extra = self.before_frame + self.garbage
        for datagram in self.before_frame:
            self.server.send_raw(datagram)
        self.before_frame = []
        if self.streaming:
            position, quat = self._motive_pose(now_s)
            if self.position_override is not None:
                position = self.position_override
            self.server.update_body(
                1,
                position_m=position,
                quat_xyzw=quat,
                tracking_valid=self.tracking_valid,
                in_frame=self.in_frame,
            )
            number = self.server.send_frame().frame_number
            if self.position_override is not None:
                wait_in_lockstep(lambda: source.health(now_s) == "invalid_pose", "the NaN frame")
            elif not self.in_frame:
                wait_in_lockstep(lambda: source.health(now_s) == "missing", "the frame without the body")
            elif not self.tracking_valid:
                wait_in_lockstep(lambda: source.health(now_s) == "occluded", "the occluded frame")
            else:
                wait_in_lockstep(lambda: _frame_number(source.latest(now_s)) == number, f"frame {number}")
                self.frames_sent.append((now_s, number))
        for datagram in self.garbage:
            self.server.send_raw(datagram)
        self.garbage = []
        if extra:
            wait_in_lockstep(
                lambda: source.packets_dropped >= dropped_before + len(extra), "the bad datagrams"
            )


def _frame_number(sample: PoseSample | None) -> int | None:
    return None if sample is None else sample.frame_number


class HeadsetRig:
    """A body-mode daemon whose body is the HoloLens adapter, fed by a :class:`FakeHeadset` over Zenoh.

    After every tick the headset publishes one head pose (right-handed, W_AR = W) along :attr:`path`
    while :attr:`streaming`, with :attr:`relocalization_count`; :attr:`garbage` payloads are
    published after it, once.
    """

    PREFIX = "fmtest"

    def __init__(self, headset: Any, run: LoopRun) -> None:
        self.headset = headset
        self.run = run
        self.source: Any = run.pipeline.inputs.body
        self.path = ThoraxPath.in_front_of(run.daemon)
        self.streaming = True
        self.relocalization_count = 0
        self.garbage: list[bytes] = []
        wait_in_lockstep(lambda: self.source.health(0.0) != "no_headset", "the headset's liveliness token")
        run.every_tick.append(self.feed)

    @classmethod
    def config(cls, endpoint: str, **overrides: Any) -> Config:
        base: dict[str, Any] = {
            "task": {"enabled": False},
            "zenoh": {"enabled": True, "listen": [endpoint], "prefix": cls.PREFIX},
            "inputs": {"body": {"kind": "hololens"}},
        }
        return loopback_config("body", **deep_merge(base, overrides))

    def feed(self, now_s: float) -> None:
        source = self.source
        received, dropped = source.received, source.dropped
        if self.streaming:
            self.headset.publish_pose(
                self.path.position_at(now_s),
                (0.0, 0.0, 0.0, 1.0),
                relocalization_count=self.relocalization_count,
            )
            wait_in_lockstep(lambda: source.received > received, "the head pose")
        for payload in self.garbage:
            self.headset.publish_raw(payload)
        if self.garbage:
            count = len(self.garbage)
            wait_in_lockstep(lambda: source.dropped >= dropped + count, "the bad payloads")
        self.garbage = []


class BridgeRig:
    """A body-mode daemon whose body is the bridged input (``inputs.body.kind: zenoh``), fed by a
    bridge's own Zenoh session that publishes body sample messages along :attr:`path`.

    :meth:`lose_peer` closes the bridge session (peer lost); :meth:`restart_peer` opens a new one
    (a restarted bridge or router). :meth:`burst` publishes many messages at once.
    """

    PREFIX = "fmbridge"

    def __init__(self, endpoint: str, run: LoopRun) -> None:
        from protocol.keys import Keys

        self.endpoint = endpoint
        self.run = run
        self.source: Any = run.pipeline.inputs.body
        self.key = Keys(self.PREFIX).bridged_input("body", "default")
        self.path = ThoraxPath.in_front_of(run.daemon)
        self.streaming = True
        self.garbage: list[bytes] = []
        self.frame_number = 0
        self.t_sender_s = 5000.0  # the bridge's own clock: unrelated to the daemon's
        self._session: Any = None
        self._publisher: Any = None
        self.restart_peer()
        run.every_tick.append(self.feed)

    @classmethod
    def config(cls, endpoint: str, **overrides: Any) -> Config:
        base: dict[str, Any] = {
            "task": {"enabled": False},
            "zenoh": {"enabled": True, "listen": [endpoint], "prefix": cls.PREFIX},
            "inputs": {"body": {"kind": "zenoh", "name": "default"}},
        }
        return loopback_config("body", **deep_merge(base, overrides))

    def restart_peer(self) -> None:
        """A (new) bridge session connects to the daemon and declares its publisher."""
        from daemon.config.models import ZenohConfig
        from daemon.report.zenoh_session import open_session

        self.lose_peer()
        self._session = open_session(ZenohConfig(prefix=self.PREFIX, listen=(), connect=(self.endpoint,)))
        import zenoh

        # BLOCK, unlike a real bridge (DROP): these tests count every message that reaches the
        # daemon's adapter, so the transport must not drop one when its queue is momentarily full.
        self._publisher = self._session.declare_publisher(
            self.key, congestion_control=zenoh.CongestionControl.BLOCK
        )
        # Publish only once the daemon's subscriber is known to this session (else the first
        # messages would go nowhere, and a test could not say how many arrived).
        publisher = self._publisher
        wait_in_lockstep(lambda: bool(publisher.matching_status.matching), "the bridge's route to the daemon")

    def lose_peer(self) -> None:
        """The bridge's session goes away (process killed, cable pulled)."""
        session, self._session, self._publisher = self._session, None, None
        if session is not None:
            session.close()

    def payload(self, position_in_world: FloatArray) -> bytes:
        from protocol.samples import BodySampleMessage, encode_sample

        self.frame_number += 1
        self.t_sender_s += 0.005
        message = BodySampleMessage(
            t_sender_s=self.t_sender_s,
            frame_number=self.frame_number,
            position_in_world=(
                float(position_in_world[0]),
                float(position_in_world[1]),
                float(position_in_world[2]),
            ),
            quat_xyzw=(0.0, 0.0, 0.0, 1.0),
        )
        return encode_sample(message)

    def publish(self, payloads: list[bytes], valid: int) -> None:
        """Publish ``payloads`` back to back and wait until the daemon's adapter has them all
        (``valid`` of them are expected to be stored, the rest dropped)."""
        assert self._publisher is not None, "the bridge peer is down"
        source = self.source
        received, dropped = source.received, source.dropped
        for payload in payloads:
            self._publisher.put(payload)
        invalid = len(payloads) - valid
        wait_in_lockstep(
            lambda: source.received >= received + valid and source.dropped >= dropped + invalid,
            f"{len(payloads)} bridge messages",
        )

    def feed(self, now_s: float) -> None:
        payloads = [self.payload(self.path.position_at(now_s))] if self.streaming and self._publisher else []
        garbage, self.garbage = self.garbage, []
        if payloads or garbage:
            self.publish(payloads + garbage, valid=len(payloads))
