"""The daemon side of bridge mode: input samples received over Zenoh from a bridge process.

``inputs.body.kind: zenoh`` and ``inputs.joystick.kind: zenoh`` each declare one subscriber on
``<prefix>/input/<slot>/<name>`` on the daemon's shared Zenoh session (``context.zenoh_session()``).
Each payload is decoded (``protocol.samples``) on a Zenoh thread, stamped with ``context.now_s()``
on receipt and written to a :class:`LatestValue`; nothing may raise there, so a bad payload is
dropped, counted, logged at a bounded rate and named in ``last_drop_reason``
(:class:`adapters.zenoh_input.DropLog`).

Time: the bridge's ``t_sender_s`` is on another machine's clock. It travels on as
``device_time_s`` (body) for latency figures only; the age of a sample is always the daemon's
receive stamp, so a bridge whose clock is far off (or restarted) changes nothing.

Health: ``"no_bridge"`` until the first valid message; then the bridge's own reason from the
newest message (its adapter's ``health()``), or the subscriber's own: ``"stale"`` (body: nothing
for ``stale_after_s``) or ``"stuck"`` (joystick: a non-zero deflection not refreshed for
``stale_after_s``; a joystick at rest is silent and that is not a fault). Safety does not depend on
these names: the daemon's body and joystick timeouts judge the receive stamps.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any, Generic, TypeVar

import numpy as np

from adapters.base import NO_ROTATION, AdapterInitError, JoystickSample, LatestValue, PoseSample
from adapters.bridge.config import ZenohBodyInputConfig, ZenohJoystickInputConfig
from adapters.registry import AdapterContext
from adapters.zenoh_input import DropLog, declare_payload_subscriber, undeclare_quietly
from common.reasons import DropReason, Health
from protocol.keys import Keys
from protocol.samples import SampleCodecError, decode_body_sample, decode_joystick_sample

ADAPTER = "zenoh"


S = TypeVar("S", PoseSample, JoystickSample)


@dataclass(frozen=True, slots=True)
class _Received(Generic[S]):
    """A stored sample with the bridge's health reason that came with it (one atomic mailbox value).

    ``healthy`` is the newest sample that came without a health reason (this one, or an older one, or
    None): a body source hands out only that, so a flagged sample can never be read together with
    the "healthy" of a newer message.
    """

    sample: S
    bridge_health: str | None
    healthy: S | None


class _BridgedInput(Generic[S]):
    """What both bridged sources share: the subscriber, the mailbox, the drop counting."""

    def __init__(self, slot: str, name: str, context: AdapterContext) -> None:
        self._context = context
        self.key = Keys(context.key_prefix).bridged_input(slot, name)
        self._mailbox: LatestValue[_Received[S]] = LatestValue()
        self._drops = DropLog(f"zenoh input {self.key}", self._mailbox.count_dropped, context.now_s)
        self._subscriber: Any = None

    def open(self) -> None:
        """Declare the subscriber on the daemon's Zenoh session.

        Raises:
            AdapterUnavailable: the ``eclipse-zenoh`` package is missing.
            AdapterInitError: the run has no Zenoh session, or the declaration failed.
        """
        if self._subscriber is None:
            self._subscriber = declare_payload_subscriber(
                self._context, ADAPTER, self.key, self.handle_payload, self._drops
            )

    def close(self) -> None:
        """Undeclare the subscriber (the session is the daemon's: it stays open). Idempotent."""
        undeclare_quietly(self._subscriber)
        self._subscriber = None

    def latest(self, now_s: float) -> S | None:
        """The newest valid sample, stamped on receipt; None before the first one."""
        received = self._mailbox.get()
        return None if received is None else received.sample

    @property
    def received(self) -> int:
        """Samples stored so far."""
        return self._mailbox.received

    @property
    def dropped(self) -> int:
        """Payloads rejected so far (malformed, oversized, non-finite, out of range)."""
        return self._mailbox.dropped

    @property
    def last_drop_reason(self) -> str | None:
        """Why the newest rejected payload was dropped (``wrong_type:deflection``, ``invalid_json``,
        ``oversized``; see :class:`common.reasons.DropReason`), None before the first drop."""
        return self._drops.last_reason

    def handle_payload(self, payload: bytes, receive_time_s: float) -> bool:
        """Decode and store one payload; drop and count it if it is bad.

        Args:
            payload: the message bytes as received.
            receive_time_s: daemon monotonic time of receipt [s]; the sample's only time stamp.

        Returns:
            True if a sample was stored.
        """
        try:
            received = self._parse(payload, receive_time_s)
        except SampleCodecError as error:
            self._drops.drop(error.reason, str(error))
            return False
        except ValueError as error:  # the decoded sample did not make a sample (defensive)
            self._drops.drop(DropReason.BAD_VALUE, str(error))
            return False
        if received.bridge_health is not None:
            previous = self._mailbox.get()
            received = replace(received, healthy=None if previous is None else previous.healthy)
        self._mailbox.put(received)
        return True

    def _parse(self, payload: bytes, receive_time_s: float) -> _Received[S]:
        raise NotImplementedError

    def _last(self) -> _Received[S] | None:
        return self._mailbox.get()


class BridgedBodySource(_BridgedInput[PoseSample]):
    """A :class:`adapters.base.BodyPoseSource` fed by a bridge's ``<prefix>/input/body/<name>``.

    Args:
        config: the bridge's name and the staleness bound.
        context: the daemon's clock, key prefix and shared Zenoh session.
    """

    def __init__(self, config: ZenohBodyInputConfig, context: AdapterContext) -> None:
        super().__init__("body", config.name, context)
        self._config = config

    def latest(self, now_s: float) -> PoseSample | None:
        """The newest sample that came without a health reason; None before the first one.

        A flagged sample (``health: "occluded"``) is never handed out, whatever order the daemon
        reads ``latest()`` and ``health()`` in: the body's age counts from the last healthy sample.
        """
        received = self._mailbox.get()
        return None if received is None else received.healthy

    def health(self, now_s: float) -> str | None:
        """None, or ``"no_bridge"``, ``"stale"`` or the bridge's own reason (in that precedence).

        Args:
            now_s: the daemon's monotonic time [s].
        """
        last = self._last()
        if last is None:
            return Health.NO_BRIDGE
        if now_s - last.sample.receive_time_s > self._config.stale_after_s:
            return Health.STALE
        return last.bridge_health

    def _parse(self, payload: bytes, receive_time_s: float) -> _Received[PoseSample]:
        message = decode_body_sample(payload)
        quat_xyzw = np.array(message.quat_xyzw, dtype=np.float64)
        # The codec accepts a norm within 1 %: hand out an exact rotation, as the local adapters do.
        quat_xyzw /= np.linalg.norm(quat_xyzw)
        sample = PoseSample(
            position_in_world=np.array(message.position_in_world, dtype=np.float64),
            quat_xyzw=quat_xyzw,
            receive_time_s=receive_time_s,
            device_time_s=message.t_sender_s,
            frame_number=message.frame_number,
        )
        return _Received(sample, message.health, sample)


class BridgedJoystickSource(_BridgedInput[JoystickSample]):
    """A :class:`adapters.base.JoystickSource` fed by a bridge's ``<prefix>/input/joystick/<name>``.

    Args:
        config: the bridge's name and the stuck bound.
        context: the daemon's clock, key prefix and shared Zenoh session.
    """

    def __init__(self, config: ZenohJoystickInputConfig, context: AdapterContext) -> None:
        super().__init__("joystick", config.name, context)
        self._config = config

    def health(self, now_s: float) -> str | None:
        """None, or ``"no_bridge"``, the bridge's own reason, or ``"stuck"`` (in that precedence).

        Args:
            now_s: the daemon's monotonic time [s].
        """
        last = self._last()
        if last is None:
            return Health.NO_BRIDGE
        if last.bridge_health is not None:
            return last.bridge_health
        sample = last.sample
        if np.any(sample.deflection != 0.0) and now_s - sample.receive_time_s > self._config.stale_after_s:
            return Health.STUCK
        return None

    def _parse(self, payload: bytes, receive_time_s: float) -> _Received[JoystickSample]:
        message = decode_joystick_sample(payload)
        rotation = message.rotation_deflection
        sample = JoystickSample(
            deflection=np.array(message.deflection, dtype=np.float64),
            buttons=message.buttons,
            receive_time_s=receive_time_s,
            rotation_deflection=NO_ROTATION if rotation is None else np.array(rotation, dtype=np.float64),
        )
        return _Received(sample, message.health, sample)


def create_body_source(config: ZenohBodyInputConfig, context: AdapterContext) -> BridgedBodySource:
    """Registry factory for ``inputs.body.kind: zenoh`` (not yet opened: the daemon calls ``open()``)."""
    if not isinstance(config, ZenohBodyInputConfig):
        raise AdapterInitError(ADAPTER, f"expected a ZenohBodyInputConfig, got {type(config).__name__}")
    return BridgedBodySource(config, context)


def create_joystick_source(
    config: ZenohJoystickInputConfig, context: AdapterContext
) -> BridgedJoystickSource:
    """Registry factory for ``inputs.joystick.kind: zenoh`` (not yet opened)."""
    if not isinstance(config, ZenohJoystickInputConfig):
        raise AdapterInitError(ADAPTER, f"expected a ZenohJoystickInputConfig, got {type(config).__name__}")
    return BridgedJoystickSource(config, context)
