"""Every backend of each seam, on its fakes, behind one small rig interface (for the contract tests).

A rig owns one adapter (``rig.source`` or ``rig.robot``, built but not opened), the daemon clock it
was handed (a :class:`~daemon.clock.SimulatedClock`, so receive stamps are exact) and whatever
stands in for the device: the fake Motive server over loopback UDP, the fake headset or a bridge
process's session over loopback Zenoh (``tcp/127.0.0.1:<free port>``, no scouting), the HID
stand-in, the Kortex stand-in, the simulated participant watching a scripted display.

The daemon clock starts at ``DAEMON_START_S``, far from any sender's clock, so that a sample
stamped with the sender's time instead of the daemon's cannot pass by accident.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from adapters import registry
from adapters.base import AdapterError, AdapterOperationError
from adapters.bridge.config import ZenohBodyInputConfig, ZenohJoystickInputConfig
from adapters.kinova.config import KortexRobotConfig
from adapters.kinova.kortex_robot import KortexRobot
from adapters.loopback.config import FakeRobotConfig, SimulatedBodyConfig, SimulatedJoystickConfig
from adapters.registry import AdapterContext
from daemon.clock import SimulatedClock
from daemon.config.models import Config
from daemon.control.robot_model import RobotModel
from daemon.runtime import robot_description
from protocol.samples import BodySampleMessage, JoystickSampleMessage, encode_sample
from protocol.state import SourceMessage, SourcesMessage, StateMessage

from .kortex_standin import StandinGen3
from .realtime import wait_until
from .zenoh_loopback import hermetic_config, loopback_endpoint

DAEMON_START_S = 5000.0
WAIT_S = 8.0  # a loaded machine only makes a loopback round trip slower
# The pose every sending fake sends, as it must come out in W (identity registrations).
POSITION_IN_WORLD = np.array([0.5, -0.25, 1.6])
QUAT_IN_WORLD_XYZW = np.array([0.0, 0.0, 0.6, 0.8])  # a turn about W's z
MOVING_DEFLECTION = np.array([0.5, -0.25, 0.0])


def daemon_config() -> Config:
    """The loopback daemon's configuration (no Zenoh): the simulated participant and the arm model."""
    return Config.model_validate({"zenoh": {"enabled": False}})


def gen3_description() -> Any:
    config = daemon_config()
    return robot_description(config, RobotModel.from_config(config.robot))


# -- sources -------------------------------------------------------------------------------------


class SourceRig:
    """One input backend. Subclasses set ``source`` and implement the sending side.

    Attributes:
        sender_stamps: the backend's sender puts its own stamp in ``device_time_s``.
        rest_before_first_sample: ``latest`` gives a documented at-rest value before anything was
            received (the simulated hand rests on the joystick) instead of None.
        receives: the source receives from elsewhere (a socket, a session, a HID queue), so after
            ``close`` nothing more may reach it.
        expected_position_in_world / position_tolerance_m: where the sent pose must come out in W.
    """

    sender_stamps = False
    rest_before_first_sample = False
    receives = True
    expected_position_in_world: np.ndarray | None = POSITION_IN_WORLD
    position_tolerance_m = 1e-6
    source: Any

    def __init__(self) -> None:
        self.clock = SimulatedClock(start_s=DAEMON_START_S)

    def open(self) -> None:
        """Open the source and wait until the sender can reach it."""
        self.source.open()

    def emit(self, moving: bool = True) -> None:
        """Send one valid sample and wait until the source has stored it."""
        raise NotImplementedError

    def drop_one(self) -> bool:
        """Send one malformed message and wait until it is counted; False if the backend has none."""
        return False

    def push(self) -> None:
        """Send one valid sample without waiting (the source may be closed)."""

    def teardown(self) -> None:
        """Close the source (again) and the fakes behind it."""
        self.source.close()

    def _wait_received(self, send: Callable[[], object], what: str) -> None:
        before = self.source.received
        wait_until(lambda: self.source.received > before, what, WAIT_S, action=send)


def _display_state(t_s: float) -> StateMessage:
    """What the headset shows at the start of a session: the arm at rest, disarmed, no target."""
    source = SourceMessage(state="missing", age_s=None, frame_number=None, dropped=0, health=None)
    effector = (0.45, 0.0, 0.43)
    return StateMessage(
        t=t_s, seq=0, mode="body", status="disarmed", stop_reason=None,
        sources=SourcesMessage(body=source, joystick=source), condition_number=5.0,
        body_pose_in_world=None, link_in_body=(0.0, 0.0, 0.0), joystick_velocity_in_world=(0.0, 0.0, 0.0),
        desired_position_in_world=effector, effector_position_in_world=effector,
        joint_positions=(0.0,) * 7, joint_velocity_command=(0.0,) * 7, target=None,
    )  # fmt: skip


class _SimulatedRig(SourceRig):
    """The simulated participant, built through the registry as the loopback daemon builds it."""

    receives = False
    slot = ""

    def __init__(self) -> None:
        super().__init__()
        config = daemon_config()
        self._observers: list[Callable[[StateMessage], None]] = []
        self.context = AdapterContext(
            now_s=self.clock.now, config=config, observe_state=self._observers.append
        )
        slot_config = SimulatedBodyConfig() if self.slot == "body" else SimulatedJoystickConfig()
        self.source = registry.create(self.slot, slot_config, self.context)
        effector = np.array(_display_state(0.0).effector_position_in_world)
        self.expected_position_in_world = effector + np.array(
            config.simulated_operator.thorax_offset_from_effector_m
        )
        self._shown = False

    def emit(self, moving: bool = True) -> None:
        if not self._shown:  # the participant takes position when the display first shows the arm
            for observe in self._observers:
                observe(_display_state(self.clock.now()))
            self._shown = True


class SimulatedBodyRig(_SimulatedRig):
    slot = "body"
    position_tolerance_m = 0.02  # postural sway


class SimulatedJoystickRig(_SimulatedRig):
    slot = "joystick"
    rest_before_first_sample = True


class NatNetRig(SourceRig):
    """The NatNet client and the fake Motive server (NatNet 4.1) over loopback UDP."""

    sender_stamps = True

    def __init__(self) -> None:
        from adapters.natnet.config import NatNetConfig
        from adapters.natnet.fake_motive import FakeMotiveServer, FakeRigidBody
        from adapters.natnet.packets import NatNetVersion

        super().__init__()
        self.server = FakeMotiveServer(NatNetVersion(4, 1)).start()
        x, y, z = POSITION_IN_WORLD  # Motive is Y-up: W (x, y, z) is Motive (x, z, -y)
        qx, qy, qz, qw = QUAT_IN_WORLD_XYZW
        position = (float(np.float32(x)), float(np.float32(z)), float(np.float32(-y)))
        quat = (float(qx), float(qz), float(-qy), float(qw))
        self.server.set_body(FakeRigidBody(1, "thorax", position, quat))
        self.position_tolerance_m = 1e-6
        config = NatNetConfig(rigid_body_name="thorax", command_port=self.server.command_port)
        self.source = registry.create("body", config, AdapterContext(now_s=self.clock.now))

    def open(self) -> None:
        self.source.open()
        wait_until(lambda: self.source.model_def is not None, "the NatNet handshake", WAIT_S)

    def emit(self, moving: bool = True) -> None:
        before = self.source.samples_received
        self.server.send_frame()
        wait_until(lambda: self.source.samples_received > before, "a NatNet frame", WAIT_S)

    def drop_one(self) -> bool:
        before = self.source.dropped
        self.server.send_raw(b"not natnet at all")
        wait_until(lambda: self.source.dropped > before, "the dropped datagram", WAIT_S)
        return True

    def push(self) -> None:
        self.server.send_frame()

    def teardown(self) -> None:
        self.source.close()
        self.server.stop()


class HoloLensRig(SourceRig):
    """The HoloLens subscriber on the daemon's session and the fake headset on its own, over Zenoh."""

    sender_stamps = True

    def __init__(self) -> None:
        import zenoh

        from adapters.hololens.config import HoloLensConfig
        from apps.fake_headset import FakeHeadset

        super().__init__()
        endpoint = loopback_endpoint()
        self.session: Any = zenoh.open(hermetic_config(listen=[endpoint]))
        context = AdapterContext(
            now_s=self.clock.now, key_prefix="contract", zenoh_session=lambda: self.session
        )
        self.source = registry.create("body", HoloLensConfig(), context)
        # The headset's own time line: nowhere near the daemon's.
        self.headset = FakeHeadset(
            connect=[endpoint], key_prefix="contract", frame="right_handed_z_up", clock=lambda: -1000.0
        )

    def open(self) -> None:
        self.source.open()
        self.headset.open()
        wait_until(lambda: self.source.health(self.clock.now()) != "no_headset", "the headset", WAIT_S)

    def push(self) -> None:
        self.headset.publish_pose(tuple(POSITION_IN_WORLD.tolist()), tuple(QUAT_IN_WORLD_XYZW.tolist()))

    def emit(self, moving: bool = True) -> None:
        self._wait_received(self.push, "a head pose")

    def drop_one(self) -> bool:
        before = self.source.dropped
        self.headset.publish_raw(b"{not json")
        wait_until(lambda: self.source.dropped > before, "the dropped payload", WAIT_S)
        return True

    def teardown(self) -> None:
        self.source.close()
        self.headset.close()
        self.session.close()


class _BridgeRig(SourceRig):
    """A bridged source on the daemon's session, and a bridge's session publishing on its key."""

    sender_stamps = True
    slot = ""

    def __init__(self) -> None:
        import zenoh

        super().__init__()
        endpoint = loopback_endpoint()
        self.session: Any = zenoh.open(hermetic_config(listen=[endpoint]))
        self.bridge_session: Any = zenoh.open(hermetic_config(connect=[endpoint]))
        context = AdapterContext(
            now_s=self.clock.now, key_prefix="contract", zenoh_session=lambda: self.session
        )
        config = ZenohBodyInputConfig(name="c") if self.slot == "body" else ZenohJoystickInputConfig(name="c")
        self.source = registry.create(self.slot, config, context)
        self._block = zenoh.CongestionControl.BLOCK
        self.moving = True

    def payload(self) -> bytes:
        raise NotImplementedError

    def push(self) -> None:
        self.bridge_session.put(self.source.key, self.payload(), congestion_control=self._block)

    def emit(self, moving: bool = True) -> None:
        self.moving = moving
        self._wait_received(self.push, f"a bridged {self.slot} sample")

    def drop_one(self) -> bool:
        before = self.source.dropped
        self.bridge_session.put(self.source.key, b"garbage", congestion_control=self._block)
        wait_until(lambda: self.source.dropped > before, "the dropped payload", WAIT_S)
        return True

    def teardown(self) -> None:
        self.source.close()
        self.bridge_session.close()
        self.session.close()


class BridgeBodyRig(_BridgeRig):
    slot = "body"

    def payload(self) -> bytes:
        message = BodySampleMessage(
            t_sender_s=-77.0,
            frame_number=3,
            position_in_world=tuple(POSITION_IN_WORLD.tolist()),
            quat_xyzw=tuple(QUAT_IN_WORLD_XYZW.tolist()),
        )
        return encode_sample(message)


class BridgeJoystickRig(_BridgeRig):
    slot = "joystick"

    def payload(self) -> bytes:
        deflection = MOVING_DEFLECTION if self.moving else np.zeros(3)
        message = JoystickSampleMessage(
            t_sender_s=-77.0, deflection=tuple(deflection.tolist()), buttons=(False, True)
        )
        return encode_sample(message)


class SpaceMouseRig(SourceRig):
    """The SpaceMouse adapter over the HID stand-in (a Compact), read step by step (no thread)."""

    def __init__(self) -> None:
        from adapters.spacemouse.config import SpaceMouseConfig
        from adapters.spacemouse.device import SpaceMouseSource

        from .spacemouse_fakes import StandInHidBus, StandInHidDevice

        super().__init__()
        # Unpadded reads, so that a short report reaches the parser as the kernel would hand it.
        self.device = StandInHidDevice(pad_to_buffer=False)
        self.bus = StandInHidBus(self.device)
        self.source = SpaceMouseSource(
            SpaceMouseConfig(),
            AdapterContext(now_s=self.clock.now),
            enumerate_hid=self.bus.enumerate,
            port_of=self.bus.port_of,
            start_reader=False,
        )

    def push(self) -> None:
        from .spacemouse_fakes import translation_report

        self.device.send(translation_report(175, 88, 0))  # full scale is 350

    def emit(self, moving: bool = True) -> None:
        from .spacemouse_fakes import translation_report

        self.device.send(translation_report(175, 88, 0) if moving else translation_report(0, 0, 0))
        if self.source.poll_once() < 1:
            raise AssertionError("the stand-in's report was not read")

    def drop_one(self) -> bool:
        before = self.source.dropped
        self.device.send(b"\x03")  # a one-byte button report: pyspacemouse's parser chokes on it
        self.source.poll_once()
        return bool(self.source.dropped > before)


BODY_RIGS: dict[str, Callable[[], SourceRig]] = {
    "simulated": SimulatedBodyRig,
    "natnet": NatNetRig,
    "hololens": HoloLensRig,
    "bridge": BridgeBodyRig,
}
JOYSTICK_RIGS: dict[str, Callable[[], SourceRig]] = {
    "simulated": SimulatedJoystickRig,
    "spacemouse": SpaceMouseRig,
    "bridge": BridgeJoystickRig,
}


# -- robots --------------------------------------------------------------------------------------


class RobotRig:
    """One robot backend: the adapter (not opened), its clock, and a look at what the arm executes.

    Attributes:
        wrong_length_error: what a wrongly sized command raises (the seam asks for an AdapterError).
    """

    wrong_length_error: type[Exception] = AdapterError
    robot: Any

    def __init__(self) -> None:
        self.clock = SimulatedClock(start_s=DAEMON_START_S)
        self.description = gen3_description()
        self.context = AdapterContext(now_s=self.clock.now, robot=self.description)

    def advance(self, dt_s: float) -> None:
        """Let ``dt_s`` [s] of daemon time pass, as a running process does."""
        self.clock.advance(dt_s)

    def executed_rad_s(self) -> np.ndarray:
        """The joint speeds the arm itself is holding now [rad/s]."""
        raise NotImplementedError

    def stops_received(self) -> int:
        raise NotImplementedError

    def teardown(self) -> None:
        self.robot.close()


class FakeRobotRig(RobotRig):
    """The loopback arm, built through the registry."""

    wrong_length_error = AdapterOperationError

    def __init__(self) -> None:
        super().__init__()
        self.robot = registry.create("robot", FakeRobotConfig(), self.context)

    def executed_rad_s(self) -> np.ndarray:
        return np.asarray(self.robot.active_command_rad_s)

    def stops_received(self) -> int:
        return int(self.robot.stops_received)


class KortexRig(RobotRig):
    """The Kortex adapter over the Kortex stand-in (a simulated Gen3 7-DOF)."""

    def __init__(self) -> None:
        super().__init__()
        self.arm = StandinGen3(now_s=self.clock.now)
        self.robot = KortexRobot(KortexRobotConfig.model_validate({}), self.context, self.arm.modules())

    def advance(self, dt_s: float) -> None:
        self.clock.advance(dt_s)
        self.arm.settle()  # the keep-alive threads see each instant, as in a running process

    def executed_rad_s(self) -> np.ndarray:
        self.arm.update()
        return np.radians(self.arm.speeds_deg_s)

    def stops_received(self) -> int:
        return len(self.arm.named("Stop"))


ROBOT_RIGS: dict[str, Callable[[], RobotRig]] = {"fake": FakeRobotRig, "kortex": KortexRig}
