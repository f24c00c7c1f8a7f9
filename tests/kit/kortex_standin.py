"""A stand-in for Kinova's ``kortex_api``: the same class, method and field names, a simulated Gen3.

``StandinGen3.modules()`` returns a :class:`~adapters.kinova.kortex_session.KortexModules` whose
transports, routers, session managers and clients all talk to one simulated arm. The arm behaves
like the real one where the adapter's safety depends on it:

- a joint speed command [deg/s] holds until replaced or ``Stop()`` (``duration`` is ignored);
- positions are reported in 0..360 deg, velocities in deg/s, as float32 (protobuf ``float``);
- the robot-side watchdog: motion stops when the TCP connection has been silent for its session's
  ``connection_inactivity_timeout``;
- each ``SessionManager`` runs a keep-alive thread, as the real one does: every 10 ms it looks,
  and after more than 150 ms without a request on its router it sends ``KeepAlive``. So a silent
  control loop never trips the robot-side watchdog; only a frozen process does (the thread
  silent too: :meth:`StandinGen3.suspend_keep_alive`, or one jump of a fake clock, in which no
  thread ran) or a dropped link;
- the transports open IPv4 sockets, as the real ones do: an IPv6 address fails in ``connect``
  with the same ``socket.gaierror``;
- in fault (ArmState IN_FAULT = 4) the arm halts and refuses speed commands with the server
  error the real base gives: ``KServerException`` ERROR_DEVICE (3) / ROBOT_IN_FAULT (22);
- calls need a connected transport and an open session; messages refuse unknown fields and
  values of the wrong type, like protobuf messages.

Every call is recorded with the values it got (``calls``; keep-alives apart, in
``keep_alives``). Faults, call failures, blocking calls and router errors can be injected. Time
comes from the injected ``now_s`` (a fake clock in tests): a test that steps a fake clock calls
:meth:`StandinGen3.settle` after each step, so the keep-alive threads have looked at that instant
before the next one (a running process), while a jump with no settle is a frozen one.
"""

# The stand-in keeps Kortex's own spelling (CreateSession, KServerException, deviceId...).
# ruff: noqa: N802

from __future__ import annotations

import functools
import math
import socket
import struct
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import TYPE_CHECKING, Any, ClassVar

from adapters.kinova.kortex_session import KortexModules

ARMSTATE_IN_FAULT = 4
ARMSTATE_SERVOING_READY = 7
# Errors.ErrorCodes and Errors.SubErrorCodes, the few the stand-in answers with.
ERROR_DEVICE = 3
ERROR_INTERNAL = 4
SUB_ERROR_METHOD_FAILED = 1
SUB_ERROR_ROBOT_IN_FAULT = 22
_ERROR_NAMES = {ERROR_DEVICE: "ERROR_DEVICE", ERROR_INTERNAL: "ERROR_INTERNAL"}
_SUB_ERROR_NAMES = {SUB_ERROR_METHOD_FAILED: "METHOD_FAILED", SUB_ERROR_ROBOT_IN_FAULT: "ROBOT_IN_FAULT"}
# The real SessionManager: m_keepAliveInterval_ms = 150, its thread sleeps 10 ms between looks,
# and a KeepAlive waits at most 0.8 x 150 ms for its answer.
KEEP_ALIVE_INTERVAL_S = 0.150
KEEP_ALIVE_POLL_S = 0.010
KEEP_ALIVE_TIMEOUT_MS = 120


class KServerException(Exception):
    """As ``kortex_api.Exceptions.KServerException``: the robot answered with an error.

    The same attributes and methods (``error_code``, ``error_sub_code``, ``get_error_code()``,
    ``get_error_sub_code()``) and the same ``str()``: ``Server error name=..., sub name=... => ...``.
    """

    def __init__(
        self,
        description: str,
        error_code: int = ERROR_INTERNAL,
        error_sub_code: int = SUB_ERROR_METHOD_FAILED,
    ) -> None:
        super().__init__(description)
        self.description = description
        self.error_code = error_code
        self.error_sub_code = error_sub_code

    def __str__(self) -> str:
        code_name = _ERROR_NAMES[self.error_code]
        sub_code_name = _SUB_ERROR_NAMES[self.error_sub_code]
        return f"Server error name={code_name}, sub name={sub_code_name} => {self.description} \n"

    def get_error_code(self) -> int:
        return self.error_code

    def get_error_sub_code(self) -> int:
        return self.error_sub_code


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
    keep_alives: list[Call] = field(default_factory=list)
    watchdog_stops: int = 0

    def __post_init__(self) -> None:
        if not self.positions_deg:
            self.positions_deg = [0.0] * self.joint_count
        self.speeds_deg_s = [0.0] * self.joint_count
        self._lock = threading.RLock()
        self._t_s = self.now_s()
        # The last request that reached the arm on each connection [s]: what the robot-side
        # watchdog measures silence from, and what the keep-alive threads wait 150 ms after.
        self._last_request_s: dict[str, float] = {}
        self._keep_alive_threads: list[_KeepAliveThread] = []
        self._keep_alive_suspended = False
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

    def suspend_keep_alive(self) -> None:
        """Silence the keep-alive threads: with no tick either, the process looks frozen to the arm."""
        self._keep_alive_suspended = True

    def resume_keep_alive(self) -> None:
        self._keep_alive_suspended = False
        self.settle()

    def settle(self, timeout_s: float = 5.0) -> None:
        """Wait [wall s] until every running keep-alive thread has looked at the current instant.

        Between two steps of a fake clock this is what a running process does: its keep-alive
        thread gets to act at each instant. Suspended or stopped threads are not waited for.
        """
        now_s = self.now_s()
        deadline_s = time.monotonic() + timeout_s
        for thread in list(self._keep_alive_threads):
            while thread.running and not self._keep_alive_suspended and thread.looked_at_s < now_s:
                if time.monotonic() > deadline_s:
                    raise AssertionError(f"keep-alive thread {thread.name} did not look at t={now_s}")
                thread.wake.set()
                time.sleep(0.0002)

    def update(self) -> None:
        """Bring the simulation to now (what an observer beside the arm sees), without a call."""
        with self._lock:
            self._advance()

    def keep_alive_times(self, channel: str) -> list[float]:
        """When each ``KeepAlive`` on ``channel`` ("tcp" or "udp") reached the arm [s]."""
        return [call.time_s for call in self.keep_alives if call.args == channel]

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

    def _enter(
        self,
        name: str,
        args: Any,
        options: Any = None,
        channel: str | None = None,
        record: list[Call] | None = None,
    ) -> None:
        """Record a call (in ``record``, ``calls`` by default), apply injected failures, check the
        session, advance the simulation, note the request on its connection."""
        timeout_ms = None if options is None else int(options.timeout_ms)
        with self._lock:
            self._advance()
            (self.calls if record is None else record).append(Call(name, args, self._t_s, timeout_ms))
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
            with self._lock:
                self._last_request_s[channel] = self._t_s

    def _advance(self) -> None:
        now_s = self.now_s()
        if now_s <= self._t_s:
            return
        # Speed commands go over TCP: the motion belongs to the TCP connection's session.
        timeout_ms = self.sessions.get("tcp", {}).get("connection_inactivity_timeout", 0)
        last_request_s = self._last_request_s.get("tcp", self._t_s)
        deadline_s = last_request_s + timeout_ms / 1000.0 if timeout_ms else math.inf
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
        # The real TCPTransport and UDPTransport make socket.socket(AF_INET, ...) and connect it to
        # (ip, port): an IPv6 address fails there with this gaierror. Numeric only: no DNS in tests.
        kind = socket.SOCK_STREAM if self.kind == "tcp" else socket.SOCK_DGRAM
        socket.getaddrinfo(ip, port, socket.AF_INET, kind, 0, socket.AI_NUMERICHOST)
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
    """As ``kortex_api.SessionManager``: a session, and a keep-alive thread started with it."""

    def __init__(self, robot: StandinGen3, router: _RouterClient) -> None:
        self.robot, self.kind = robot, router.transport.kind
        self._keep_alive: _KeepAliveThread | None = None

    def CreateSession(self, createSessionInfo: CreateSessionInfo, options: Any = None) -> None:
        info = {name: getattr(createSessionInfo, name) for name in CreateSessionInfo._scalars}
        self.robot._enter(f"{self.kind}.CreateSession", info, options)
        if self.kind not in self.robot.connected:
            raise KClientException("CreateSession: transport not connected")
        with self.robot._lock:
            self.robot.sessions[self.kind] = info
            self.robot._last_request_s[self.kind] = self.robot._t_s
        self._keep_alive = _KeepAliveThread(self.robot, self.kind, info)
        self.robot._keep_alive_threads.append(self._keep_alive)
        self._keep_alive.start()

    def CloseSession(self, options: Any = None) -> None:
        if self._keep_alive is not None:  # as the real one: the thread first, then the call
            self._keep_alive.stop()
        self.robot._enter(f"{self.kind}.CloseSession", (), options)
        self.robot.sessions.pop(self.kind, None)


class _KeepAliveThread(threading.Thread):
    """The SessionManager's keep-alive thread, on the stand-in's clock.

    Every ``KEEP_ALIVE_POLL_S`` of wall time (or at once when :meth:`StandinGen3.settle` wakes it)
    it looks at the stand-in's clock; after more than 150 ms without a request on its connection
    it sends ``KeepAlive``. It ends with its session (closed, or gone with a disconnect).
    """

    def __init__(self, robot: StandinGen3, kind: str, session: dict[str, Any]) -> None:
        super().__init__(name=f"kortex-standin-keep-alive-{kind}", daemon=True)
        self.robot, self.kind, self.session = robot, kind, session
        self.wake = threading.Event()
        self.looked_at_s = -math.inf
        self._stopped = threading.Event()

    @property
    def running(self) -> bool:
        return self.is_alive() and not self._stopped.is_set()

    def stop(self) -> None:
        self._stopped.set()
        self.wake.set()
        if self is not threading.current_thread():
            self.join(timeout=2.0)

    def run(self) -> None:
        robot = self.robot
        options = RouterClientSendOptions()
        options.timeout_ms = KEEP_ALIVE_TIMEOUT_MS
        while not self._stopped.is_set():
            if robot.sessions.get(self.kind) is not self.session:
                break  # closed or disconnected under it
            now_s = robot.now_s()
            if not robot._keep_alive_suspended:
                last_request_s = robot._last_request_s.get(self.kind, now_s)
                if now_s - last_request_s > KEEP_ALIVE_INTERVAL_S:
                    try:
                        robot._enter(
                            f"{self.kind}.KeepAlive", self.kind, options, self.kind, robot.keep_alives
                        )
                    except (KClientException, KServerException):
                        break  # the link is gone: the real thread dies with it too
                self.looked_at_s = now_s
            self.wake.wait(KEEP_ALIVE_POLL_S)
            self.wake.clear()
        self._stopped.set()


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
            raise KServerException(
                "Failed to execute command: the arm is in fault state", ERROR_DEVICE, SUB_ERROR_ROBOT_IN_FAULT
            )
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
