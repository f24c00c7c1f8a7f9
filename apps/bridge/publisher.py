"""The bridge process: a local input adapter whose samples are published on Zenoh.

``bodylink bridge body|joystick --config bridge.yaml --name NAME`` runs on the machine the device
is attached to (the Motive PC's network, the PC with the SpaceMouse). It builds the adapter its
config names for the slot (``inputs.body`` or ``inputs.joystick``, the same settings the daemon
would use locally), polls ``latest()`` at a fixed rate and publishes each *new* sample on
``<prefix>/input/<slot>/<NAME>`` (``protocol.samples``); the daemon takes it with
``inputs.<slot>.kind: zenoh``.

Why new samples only: a repeat would be stamped fresh on receipt by the daemon, so an old pose or
a dead joystick's last deflection would look alive. Silence is what tells the daemon the device
stopped. Publishing uses DROP congestion control, real-time priority and express: a late sample is
worth nothing, and a queue of them must never build up.

Clock: the adapter's context clock is this process's ``time.monotonic``; it travels as
``t_sender_s`` for latency figures only (the daemon stamps on receipt).
"""

from __future__ import annotations

import contextlib
import logging
import math
import re
import sys
import time
from collections.abc import Callable
from typing import Any

from adapters import registry
from adapters.base import AdapterError, JoystickSample, PoseSample
from adapters.bridge.config import check_bridge_name
from adapters.zenoh_input import ZENOH_INSTALL_HINT
from daemon.config.models import Config
from daemon.report.zenoh_session import ZenohError, open_session
from protocol.keys import Keys
from protocol.samples import (
    HEALTH_MAX_LENGTH,
    BodySampleMessage,
    JoystickSampleMessage,
    SampleMessage,
    encode_sample,
)

EXIT_OK = 0
EXIT_FAILURE = 1
EXIT_CONFIG = 2

DEFAULT_RATE_HZ = 500.0
"""Polling at 500 Hz adds at most 2 ms: below one NatNet frame at 360 Hz or one SpaceMouse report."""
MIN_RATE_HZ = 1.0
MAX_RATE_HZ = 2000.0
SLOTS = ("body", "joystick")
# Kinds that cannot run in a bridge, and why.
_NOT_BRIDGEABLE = {
    "zenoh": "it is itself a bridged input (the bridge would republish what it receives)",
    "simulated": "the simulated operator lives inside the daemon (it watches the daemon's state)",
}

logger = logging.getLogger(__name__)


class BridgeConfigError(ValueError):
    """The config or the arguments cannot make a bridge (the message says what to change)."""


def bridged_adapter_config(config: Config, slot: str) -> Any:
    """The adapter config of ``slot`` (``inputs.body`` or ``inputs.joystick``), checked for bridging.

    Raises:
        BridgeConfigError: unknown slot, Zenoh disabled, or a kind that cannot be bridged.
    """
    if slot not in SLOTS:
        raise BridgeConfigError(f"unknown input slot {slot!r}; known: {', '.join(SLOTS)}")
    if not config.zenoh.enabled:
        raise BridgeConfigError("the bridge publishes over Zenoh: set zenoh.enabled: true")
    adapter_config = getattr(config.inputs, slot)
    kind = str(adapter_config.kind)
    if kind in _NOT_BRIDGEABLE:
        raise BridgeConfigError(f"inputs.{slot}.kind {kind} cannot run in a bridge: {_NOT_BRIDGEABLE[kind]}")
    return adapter_config


def _reason(health: str | None) -> str | None:
    """An adapter's health string as the wire accepts it (a machine-readable token)."""
    if not health:
        return None
    return re.sub(r"[^A-Za-z0-9_.:\-]", "_", health)[:HEALTH_MAX_LENGTH]


def _vector3(values: Any) -> tuple[float, float, float]:
    x, y, z = (float(value) for value in values)  # ValueError unless exactly 3
    return (x, y, z)


def _quaternion(values: Any) -> tuple[float, float, float, float]:
    x, y, z, w = (float(value) for value in values)
    return (x, y, z, w)


def sample_message(slot: str, sample: PoseSample | JoystickSample, health: str | None) -> SampleMessage:
    """The wire message of one adapter sample.

    Raises:
        ValueError: the sample is not valid on the wire (non-finite, out of range); pydantic's
            ValidationError is a ValueError.
    """
    if slot == "body" and isinstance(sample, PoseSample):
        return BodySampleMessage(
            t_sender_s=float(sample.receive_time_s),
            frame_number=None if sample.frame_number is None else int(sample.frame_number),
            position_in_world=_vector3(sample.position_in_world),
            quat_xyzw=_quaternion(sample.quat_xyzw),
            health=_reason(health),
        )
    if slot == "joystick" and isinstance(sample, JoystickSample):
        rotation = sample.rotation_deflection
        return JoystickSampleMessage(
            t_sender_s=float(sample.receive_time_s),
            deflection=_vector3(sample.deflection),
            buttons=tuple(bool(b) for b in sample.buttons),
            health=_reason(health),
            # Only from a device that turns: a translation-only message stays as it was.
            rotation_deflection=_vector3(rotation) if any(v != 0.0 for v in rotation) else None,
        )
    raise ValueError(f"a {type(sample).__name__} is not a {slot} sample")


class SampleForwarder:
    """Publishes the newest sample of an input adapter once, when it is new.

    Args:
        slot: ``body`` or ``joystick``.
        source: the opened adapter (a BodyPoseSource or a JoystickSource).
        publish: sends one payload (``publisher.put``).
    """

    def __init__(self, slot: str, source: Any, publish: Callable[[bytes], None]) -> None:
        self._slot = slot
        self._source = source
        self._publish = publish
        self._last_key: tuple[float, tuple[bool, ...]] | None = None
        self._last_health: str | None = None
        self.published = 0
        self.invalid = 0
        self.publish_errors = 0

    def poll(self, now_s: float) -> bool:
        """Publish the adapter's newest sample if it is not the one published last.

        Args:
            now_s: this process's monotonic time [s] (the adapter's clock).

        Returns:
            True if a message was published.
        """
        sample = self._source.latest(now_s)
        if sample is None:
            return False
        health = self._source.health(now_s)
        # A sample is identified by its receive stamp and its buttons: an adapter hands out the same
        # sample until its device sends another, and a button change may come with the old stamp (a
        # SpaceMouse after a full kernel queue: the stop button must still get through). A new
        # problem report goes out with the last sample (the daemon never uses a flagged sample);
        # a report that clears does not re-send an old sample, which the daemon would stamp fresh.
        key = (float(sample.receive_time_s), tuple(getattr(sample, "buttons", ())))
        new_problem = health is not None and health != self._last_health
        self._last_health = health
        if key == self._last_key and not new_problem:
            return False
        self._last_key = key
        try:
            payload = encode_sample(sample_message(self._slot, sample, health))
        except ValueError as error:
            self.invalid += 1
            if self.invalid == 1:
                logger.warning("bridge: %s sample not publishable, dropped: %s", self._slot, error)
            return False
        try:
            self._publish(payload)
        except Exception as error:  # zenoh.ZError: keep bridging; the daemon sees the gap as silence
            self.publish_errors += 1
            if self.publish_errors == 1:
                logger.warning("bridge: publishing failed: %s", error)
            return False
        self.published += 1
        return True


def run_at_rate(
    rate_hz: float,
    stop: Callable[[], bool],
    step: Callable[[float], object],
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
) -> int:
    """Call ``step(now_s)`` on an absolute tick grid of ``1 / rate_hz`` until ``stop()``.

    A late tick does not shift the grid; ticks that can no longer be on time are skipped.

    Args:
        rate_hz: tick rate [Hz].
        stop: checked before every tick.
        step: the work of one tick, given the clock's time [s].
        clock: monotonic time [s].
        sleep: waits a number of seconds.

    Returns:
        The number of skipped ticks.
    """
    period_s = 1.0 / rate_hz
    next_s = clock()
    skipped = 0
    while not stop():
        step(clock())
        next_s += period_s
        now_s = clock()
        if now_s > next_s:
            behind = math.floor((now_s - next_s) / period_s)
            skipped += behind
            next_s += behind * period_s
        else:
            sleep(next_s - now_s)
    return skipped


def _fail(message: str) -> None:
    print(f"bodylink bridge: {message}", file=sys.stderr, flush=True)


def run_bridge(config: Config, slot: str, name: str, rate_hz: float, stop: Callable[[], bool]) -> int:
    """Run the bridge until ``stop()`` returns True.

    Args:
        config: the bridge's configuration: ``inputs.<slot>`` names the local adapter, ``zenoh``
            the session (usually ``connect`` to the daemon's endpoint, ``listen: []``).
        slot: ``body`` or ``joystick``.
        name: the bridge's name, the last chunk of ``<prefix>/input/<slot>/<name>``.
        rate_hz: how often the adapter is polled [Hz].
        stop: polled every tick (a signal handler sets what it returns).

    Returns:
        0 after a requested stop, 2 for a config or argument that cannot make a bridge, 1 when the
        adapter or the Zenoh session fails. Everything opened is closed on every exit path.
    """
    try:
        adapter_config = bridged_adapter_config(config, slot)
        check_bridge_name(name)
        if not (math.isfinite(rate_hz) and MIN_RATE_HZ <= rate_hz <= MAX_RATE_HZ):
            raise BridgeConfigError(f"--rate-hz {rate_hz} is not within {MIN_RATE_HZ:g} to {MAX_RATE_HZ:g}")
    except ValueError as error:
        _fail(str(error))
        return EXIT_CONFIG
    try:
        import zenoh
    except ImportError:
        _fail(ZENOH_INSTALL_HINT)
        return EXIT_FAILURE
    key = Keys(config.zenoh.prefix).bridged_input(slot, name)
    try:
        with contextlib.ExitStack() as stack:
            session = open_session(config.zenoh)
            stack.callback(session.close)
            try:
                publisher = session.declare_publisher(
                    key,
                    encoding=zenoh.Encoding.APPLICATION_JSON,
                    congestion_control=zenoh.CongestionControl.DROP,
                    priority=zenoh.Priority.REAL_TIME,
                    express=True,
                )
            except Exception as error:  # zenoh.ZError
                raise ZenohError(f"cannot declare the publisher on {key}: {error}") from error
            stack.callback(_undeclare, publisher)
            context = registry.AdapterContext(
                now_s=time.monotonic,
                key_prefix=config.zenoh.prefix,
                zenoh_session=lambda: session,
                config=config,
            )
            adapter = registry.create(slot, adapter_config, context)
            # Registered before open(): an adapter that fails half-way releases what it opened.
            stack.callback(adapter.close)
            adapter.open()
            forwarder = SampleForwarder(slot, adapter, publisher.put)
            print(
                f"bodylink bridge: inputs.{slot} ({adapter_config.kind}) -> {key} at {rate_hz:g} Hz",
                flush=True,
            )
            skipped = run_at_rate(rate_hz, stop, forwarder.poll)
            print(
                f"bodylink bridge: stopped; published {forwarder.published}, invalid {forwarder.invalid}, "
                f"publish errors {forwarder.publish_errors}, skipped ticks {skipped}",
                flush=True,
            )
    except (AdapterError, ZenohError, OSError) as error:
        _fail(f"cannot run: {error}")
        return EXIT_FAILURE
    return EXIT_OK


def _undeclare(publisher: Any) -> None:
    # The session may be gone already; there is nothing left to release then.
    with contextlib.suppress(Exception):
        publisher.undeclare()
