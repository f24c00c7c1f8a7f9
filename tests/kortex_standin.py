"""A stand-in for Kinova's ``kortex_api``: the same class, method and field names, a simulated Gen3.

``StandinGen3.modules()`` returns a :class:`~adapters.kinova.kortex_session.KortexModules` whose
transports, routers, session managers and clients all talk to one simulated arm. The arm behaves
like the real one where the adapter's safety depends on it:

- a joint speed command [deg/s] holds until replaced or ``Stop()`` (``duration`` is ignored);
- positions are reported in 0..360 deg, velocities in deg/s, as float32 (protobuf ``float``);
- the robot-side watchdog: motion stops when the TCP session has been silent for its
  ``connection_inactivity_timeout`` (the real ``SessionManager`` also runs a keep-alive thread,
  which the stand-in does not have);
- in fault (ArmState IN_FAULT = 4) the arm halts and refuses speed commands with a server error;
- calls need a connected transport and an open session; messages refuse unknown fields and
  values of the wrong type, like protobuf messages.

Every call is recorded with the values it got (``calls``). Faults, call failures, blocking calls
and router errors can be injected. Time comes from the injected ``now_s`` (a fake clock in tests).
"""

# The stand-in keeps Kortex's own spelling (CreateSession, KServerException, deviceId...).
# ruff: noqa: N802

from __future__ import annotations

import functools
import math
import struct
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import TYPE_CHECKING, Any, ClassVar

from adapters.kinova.kortex_session import KortexModules

ARMSTATE_IN_FAULT = 4
ARMSTATE_SERVOING_READY = 7


class KServerException(Exception):
    """As ``kortex_api.Exceptions.KServerException``: the robot answered with an error."""


class KClientException(Exception):
    """As ``kortex_api.Exceptions.KClientException``: the client could not complete the call."""


# -- protobuf-like messages ------------------------------------------------------------------------


def _float32(value: float) -> float:
    result: float = struct.unpack("<f", struct.pack("<f", value))[0]
    return result


class _Repeated:
    """A repeated message field: ``add()``, ``len``, indexing, iteration, ``del field[:]``."""

    def __init__(self, make: Callable[[], Any]) -> None:
        self._make = make
        self._items: list[Any] = []

    def add(self) -> Any:
        item = self._make()
        self._items.append(item)
        return item

    def __len__(self) -> int:
        return len(self._items)

    def __getitem__(self, index: int) -> Any:
        return self._items[index]

    def __delitem__(self, index: slice) -> None:
        del self._items[index]

    def __iter__(self) -> Iterator[Any]:
        return iter(self._items)


class _Message:
    """Scalar fields typed like protobuf (``float`` is float32); composite fields are read-only."""

    _scalars: ClassVar[dict[str, type]] = {}
    _composites: ClassVar[dict[str, Callable[[], Any]]] = {}

    def __init__(self, **values: Any) -> None:
        for name, kind in self._scalars.items():
            object.__setattr__(self, name, kind())
        for name, make in self._composites.items():
            object.__setattr__(self, name, make())
        for name, value in values.items():
            setattr(self, name, value)

    def __setattr__(self, name: str, value: Any) -> None:
        kind = self._scalars.get(name)
        if kind is None:
            what = "composite field, assign its members" if name in self._composites else "no such field"
            raise AttributeError(f"{type(self).__name__}.{name}: {what}")
        if kind is float and isinstance(value, int | float) and not isinstance(value, bool):
            value = _float32(float(value))
        elif not isinstance(value, kind) or isinstance(value, bool):
            raise TypeError(f"{type(self).__name__}.{name} wants {kind.__name__}, got {value!r}")
        object.__setattr__(self, name, value)

    if TYPE_CHECKING:  # fields are set per class at run time; unknown ones still raise AttributeError

        def __getattr__(self, name: str) -> Any: ...


class CreateSessionInfo(_Message):
    _scalars: ClassVar = {
        "username": str,
        "password": str,
        "session_inactivity_timeout": int,
        "connection_inactivity_timeout": int,
    }


class JointSpeed(_Message):
    _scalars: ClassVar = {"joint_identifier": int, "value": float, "duration": int}


class JointSpeeds(_Message):
    _scalars: ClassVar = {"duration": int}
    _composites: ClassVar = {"joint_speeds": lambda: _Repeated(JointSpeed)}


class ServoingModeInformation(_Message):
    _scalars: ClassVar = {"servoing_mode": int}


class JointAngle(_Message):
    _scalars: ClassVar = {"joint_identifier": int, "value": float}


class JointAngles(_Message):
    _composites: ClassVar = {"joint_angles": lambda: _Repeated(JointAngle)}


class ArmStateInformation(_Message):
    _scalars: ClassVar = {"active_state": int}


class ActuatorFeedback(_Message):
    _scalars: ClassVar = {
        "command_id": int, "status_flags": int, "position": float, "velocity": float, "torque": float,
        "fault_bank_a": int, "fault_bank_b": int, "warning_bank_a": int, "warning_bank_b": int,
    }  # fmt: skip


class BaseFeedback(_Message):
    _scalars: ClassVar = {"active_state": int, "fault_bank_a": int, "fault_bank_b": int, "arm_voltage": float}


class Feedback(_Message):
    _scalars: ClassVar = {"frame_id": int}
    _composites: ClassVar = {"base": BaseFeedback, "actuators": lambda: _Repeated(ActuatorFeedback)}


class RouterClientSendOptions:
    """As ``kortex_api.RouterClient.RouterClientSendOptions`` (same defaults)."""

    def __init__(self) -> None:
        self.andForget = False
        self.delay_ms = 0
        self.timeout_ms = 10000


Session_pb2 = SimpleNamespace(CreateSessionInfo=CreateSessionInfo)
Base_pb2 = SimpleNamespace(
    JointSpeed=JointSpeed, JointSpeeds=JointSpeeds, ServoingModeInformation=ServoingModeInformation,
    JointAngle=JointAngle, JointAngles=JointAngles, ArmStateInformation=ArmStateInformation,
    UNSPECIFIED_SERVOING_MODE=0, MULTI_LEVEL_SERVOING=1, SINGLE_LEVEL_SERVOING=2, LOW_LEVEL_SERVOING=3,
    BYPASS_SERVOING=4,
)  # fmt: skip


# -- the simulated arm and its recorder ------------------------------------------------------------


@dataclass(frozen=True)
class Call:
    """One recorded call: its name, the values it got, the stand-in time [s] and ``timeout_ms``."""

    name: str
    args: Any
    time_s: float
    timeout_ms: int | None = None


@dataclass
class _Failure:
    error: BaseException | None
    times: int | None
    block: threading.Event | None = None


@dataclass
class StandinGen3:
    """A simulated Gen3 behind the stand-in Kortex classes.

    Args:
        now_s: the clock the arm integrates on [s].
        joint_count: actuators (7 for the Gen3 7-DOF).
        positions_deg: start angles, reported modulo 360 [deg].
    """

    now_s: Callable[[], float]
    joint_count: int = 7
    positions_deg: list[float] = field(default_factory=list)
    arm_state: int = ARMSTATE_SERVOING_READY
    servoing_mode: int = 0
    base_fault_banks: tuple[int, int] = (0, 0)
    actuator_fault_banks: dict[int, tuple[int, int]] = field(default_factory=dict)
    calls: list[Call] = field(default_factory=list)
    watchdog_stops: int = 0

    def __post_init__(self) -> None:
        if not self.positions_deg:
            self.positions_deg = [0.0] * self.joint_count
        self.speeds_deg_s = [0.0] * self.joint_count
        self._lock = threading.RLock()
        self._t_s = self.now_s()
        self._last_tcp_contact_s = self._t_s
        self._failures: dict[str, _Failure] = {}
        self._error_callbacks: list[Callable[[Any], None]] = []
        self.sessions: dict[str, dict[str, Any]] = {}
        self.connected: dict[str, tuple[str, int]] = {}

    # -- test controls -------------------------------------------------------------------------------

    def modules(self) -> KortexModules:
        return KortexModules(
            TCPTransport=functools.partial(_Transport, self, "tcp"),
            UDPTransport=functools.partial(_Transport, self, "udp"),
            RouterClient=functools.partial(_RouterClient, self),
            RouterClientSendOptions=RouterClientSendOptions,
            SessionManager=functools.partial(_SessionManager, self),
            BaseClient=functools.partial(_BaseClient, self),
            BaseCyclicClient=functools.partial(_BaseCyclicClient, self),
            Session_pb2=Session_pb2,
            Base_pb2=Base_pb2,
        )

    def inject_fault(self, base_fault_bank_a: int = 0x1, actuator: int | None = None) -> None:
        """Put the arm in fault (it halts), with a fault bit in the base or one actuator (1-based)."""
        with self._lock:
            self._advance()
            self.arm_state = ARMSTATE_IN_FAULT
            self.speeds_deg_s = [0.0] * self.joint_count
            if actuator is None:
                self.base_fault_banks = (base_fault_bank_a, 0)
            else:
                self.actuator_fault_banks[actuator - 1] = (0x2, 0)

    def clear_fault(self) -> None:
        with self._lock:
            self.arm_state = ARMSTATE_SERVOING_READY
            self.base_fault_banks = (0, 0)
            self.actuator_fault_banks.clear()

    def fail(self, name: str, error: BaseException | None = None, times: int | None = None) -> None:
        """Make the next ``times`` calls of ``name`` raise ``error`` (None: every call)."""
        self._failures[name] = _Failure(error or KServerException(f"{name}: injected failure"), times)

    def block(self, name: str) -> threading.Event:
        """Make calls of ``name`` hang until the returned event is set."""
        release = threading.Event()
        self._failures[name] = _Failure(None, None, release)
        return release

    def router_error(self, message: str) -> None:
        """Call every router's error callback, as a router thread does on a transport error."""
        for callback in list(self._error_callbacks):
            callback(KClientException(message))

    def named(self, name: str) -> list[Call]:
        return [call for call in self.calls if call.name == name]

    def sent_speeds(self) -> list[list[tuple[int, float]]]:
        """Every ``SendJointSpeedsCommand``: (joint_identifier, value [deg/s]) per joint."""
        return [
            [(joint_id, value) for joint_id, value, _ in call.args]
            for call in self.named("SendJointSpeedsCommand")
        ]

    def call_names(self) -> list[str]:
        return [call.name for call in self.calls]

    # -- what the stand-in classes call --------------------------------------------------------------

    def _enter(self, name: str, args: Any, options: Any = None, channel: str | None = None) -> None:
        """Record a call, apply injected failures, check the session, advance the simulation."""
        timeout_ms = None if options is None else int(options.timeout_ms)
        with self._lock:
            self._advance()
            self.calls.append(Call(name, args, self._t_s, timeout_ms))
            failure = self._failures.get(name)
            if failure is not None and failure.times is not None:
                failure.times -= 1
                if failure.times <= 0:
                    del self._failures[name]
        if failure is not None:
            if failure.block is not None:
                failure.block.wait(timeout=10.0)
            elif failure.error is not None:
                raise failure.error
        if channel is not None:
            if channel not in self.connected or channel not in self.sessions:
                raise KClientException(f"{name}: no open {channel} session")
            if channel == "tcp":
                with self._lock:
                    self._last_tcp_contact_s = self._t_s

    def _advance(self) -> None:
        now_s = self.now_s()
        if now_s <= self._t_s:
            return
        timeout_ms = self.sessions.get("tcp", {}).get("connection_inactivity_timeout", 0)
        deadline_s = self._last_tcp_contact_s + timeout_ms / 1000.0 if timeout_ms else math.inf
        moving_until_s = min(now_s, max(deadline_s, self._t_s))
        for i, speed in enumerate(self.speeds_deg_s):
            self.positions_deg[i] += speed * (moving_until_s - self._t_s)
        if now_s >= deadline_s and any(self.speeds_deg_s):
            self.speeds_deg_s = [0.0] * self.joint_count
            self.watchdog_stops += 1
        self._t_s = now_s


class _Transport:
    def __init__(self, robot: StandinGen3, kind: str) -> None:
        self.robot, self.kind = robot, kind

    def connect(self, ip: str, port: int) -> None:
        self.robot._enter(f"{self.kind}.connect", (ip, port))
        self.robot.connected[self.kind] = (ip, port)

    def disconnect(self) -> None:
        self.robot._enter(f"{self.kind}.disconnect", ())
        self.robot.connected.pop(self.kind, None)
        self.robot.sessions.pop(self.kind, None)


class _RouterClient:
    def __init__(
        self, robot: StandinGen3, transport: _Transport, error_callback: Callable[[Any], None]
    ) -> None:
        self.robot, self.transport = robot, transport
        robot._error_callbacks.append(error_callback)


class _SessionManager:
    def __init__(self, robot: StandinGen3, router: _RouterClient) -> None:
        self.robot, self.kind = robot, router.transport.kind

    def CreateSession(self, createSessionInfo: CreateSessionInfo, options: Any = None) -> None:
        info = {name: getattr(createSessionInfo, name) for name in CreateSessionInfo._scalars}
        self.robot._enter(f"{self.kind}.CreateSession", info, options)
        if self.kind not in self.robot.connected:
            raise KClientException("CreateSession: transport not connected")
        self.robot.sessions[self.kind] = info

    def CloseSession(self, options: Any = None) -> None:
        self.robot._enter(f"{self.kind}.CloseSession", (), options)
        self.robot.sessions.pop(self.kind, None)


class _BaseClient:
    def __init__(self, robot: StandinGen3, router: _RouterClient) -> None:
        self.robot, self.channel = robot, router.transport.kind
        robot._enter("BaseClient", self.channel)

    def SetServoingMode(self, servoingmodeinformation: Any, deviceId: int = 0, options: Any = None) -> None:
        self.robot._enter("SetServoingMode", servoingmodeinformation.servoing_mode, options, self.channel)
        self.robot.servoing_mode = servoingmodeinformation.servoing_mode

    def SendJointSpeedsCommand(self, jointspeeds: Any, deviceId: int = 0, options: Any = None) -> None:
        speeds = [(s.joint_identifier, s.value, s.duration) for s in jointspeeds.joint_speeds]
        self.robot._enter("SendJointSpeedsCommand", speeds, options, self.channel)
        robot = self.robot
        if robot.arm_state == ARMSTATE_IN_FAULT:
            raise KServerException("SendJointSpeedsCommand: the arm is in fault")
        if any(not 0 <= joint_id < robot.joint_count for joint_id, _, _ in speeds):
            raise KServerException(f"SendJointSpeedsCommand: the arm has {robot.joint_count} joints")
        with robot._lock:
            for joint_id, value, _ in speeds:
                robot.speeds_deg_s[joint_id] = value

    def Stop(self, deviceId: int = 0, options: Any = None) -> None:
        self.robot._enter("Stop", (), options, self.channel)
        with self.robot._lock:
            self.robot.speeds_deg_s = [0.0] * self.robot.joint_count

    def GetMeasuredJointAngles(self, deviceId: int = 0, options: Any = None) -> JointAngles:
        self.robot._enter("GetMeasuredJointAngles", (), options, self.channel)
        angles = JointAngles()
        for i, position_deg in enumerate(self.robot.positions_deg):
            angle = angles.joint_angles.add()
            angle.joint_identifier, angle.value = i, position_deg % 360.0
        return angles

    def GetArmState(self, deviceId: int = 0, options: Any = None) -> ArmStateInformation:
        self.robot._enter("GetArmState", (), options, self.channel)
        return ArmStateInformation(active_state=self.robot.arm_state)


class _BaseCyclicClient:
    def __init__(self, robot: StandinGen3, router: _RouterClient) -> None:
        self.robot, self.channel = robot, router.transport.kind
        robot._enter("BaseCyclicClient", self.channel)

    def RefreshFeedback(self, deviceId: int = 0, options: Any = None) -> Feedback:
        robot = self.robot
        robot._enter("RefreshFeedback", (), options, self.channel)
        feedback = Feedback()
        feedback.base.active_state = robot.arm_state
        feedback.base.fault_bank_a, feedback.base.fault_bank_b = robot.base_fault_banks
        for i in range(robot.joint_count):
            actuator = feedback.actuators.add()
            actuator.position = robot.positions_deg[i] % 360.0
            actuator.velocity = robot.speeds_deg_s[i]
            actuator.fault_bank_a, actuator.fault_bank_b = robot.actuator_fault_banks.get(i, (0, 0))
        return feedback
