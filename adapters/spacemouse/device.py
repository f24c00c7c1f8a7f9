"""The 3Dconnexion SpaceMouse as a :class:`~adapters.base.JoystickSource` (translations and rotations).

Reports are parsed by ``pyspacemouse``'s own ``SpaceMouseDevice`` over an ``easyhid`` HID device,
with the adapter's device models (:mod:`adapters.spacemouse.devices`: pyspacemouse's axes, buttons
indexed by HID usage). The HID enumeration is a seam (tests hand in stand-in devices, so no
``libhidapi`` is needed to check the parsing end to end), and so is the USB port lookup.

Which interface: a device is all its HID interfaces (:mod:`adapters.spacemouse.discovery`). The
adapter opens every one (or ``interface``) and reads them all until one sends a data report
(report 1, 2 or 3): that one is kept, the others are closed. The Universal Receiver speaks on
interface 1 for a SpaceMouse Wireless and on 0 for a Pro Wireless; its other interfaces stay
silent, exactly like a device at rest. A connection that has not said one data report after
``never_spoke_after_s`` is reported ``"never_spoke"``, which stops a joystick session and blocks
arming until the device has been touched once (a push or a button): a silent receiver may be a
SpaceMouse at rest, or one switched off, out of range or on another interface, and its buttons
(the stop button) cannot be shown to work.

Axes: the deflection is in the device's own axes, ``AxisConvention.HID_Z_UP``: right-handed, +x to
the right, +y away from the user (forward), +z up (pulling the cap), each raw int16 / 350, clipped
to -1..1. The rotations (``JoystickSample.rotation_deflection``) are pyspacemouse's roll, pitch and yaw
in the same convention: right-handed turns of the cap about +x, +y and +z (yaw positive
counter-clockwise seen from above), each raw int16 / 350, clipped to -1..1; the Compact sends them in
report 2, a Wireless or a Pro in report 1 with the translation. The daemon maps these axes to W and
applies gain and deadband (rotations: only with ``control.orientation.source: joystick``).

Timing: ``pyspacemouse``'s ``read()`` parses at most one HID report per call, so the reader thread
drains each queue until it is empty, every ``poll_interval_s``. A drain that read data reports
publishes one sample stamped with ``context.now_s()``; a repeated identical report still refreshes
the stamp (a held deflection is repeated every 8 ms by a Compact, about every 16 ms by a Wireless),
so freshness means "the device said so recently".

A full kernel queue: Linux hidraw queues at most :data:`HIDRAW_QUEUE_REPORTS` reports per open node
and, when the queue is full, drops each new one. After a reader stall the queue therefore holds the
oldest reports, not the newest: a drain that read that many publishes nothing. The translation is
trusted again after the next translation report (report 1) read after the queue was emptied, the
rotation after the next report that carries it (zero until then), the buttons after the next button
report; meanwhile a new button state is published with the last
trusted deflection and its own old stamp (so a stop press still works while the value ages), and
health says ``"overrun"`` while the untrusted value is not at rest.

Rest: :func:`adapters.joystick_mapping.at_rest` with the mapping's deadband, the guard's own rule:
a value inside the deadband that stops being refreshed is rest, not ``"stuck"``. The rotations count
for rest, as in the guard, only when they drive the orientation (``control.orientation.source:
joystick``).

Unplug: on Linux hidraw, ``hid_read`` returns -1 once the device is gone, ``easyhid`` raises
``HIDException`` and ``pyspacemouse`` lets it through. The adapter closes the device, reports
``"unplugged"``, stops handing out the old deflection and retries at most once per
``reconnect_interval_s`` to open the same device (:class:`~adapters.spacemouse.discovery.DeviceIdentity`:
its serial, else its USB port, else its node), never another one that is plugged in.
"""

from __future__ import annotations

import importlib
import logging
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from adapters.base import AdapterError, AdapterInitError, AdapterUnavailable, JoystickSample, LatestValue
from adapters.joystick_mapping import JoystickMappingConfig, at_rest
from adapters.registry import AdapterContext
from adapters.spacemouse.config import SpaceMouseConfig
from adapters.spacemouse.devices import (
    BUTTON_REPORT_ID,
    ROTATION_REPORT_ID,
    TRANSLATION_REPORT_ID,
    DeviceModel,
    supported_models,
    unknown_buttons,
)
from adapters.spacemouse.discovery import (
    DeviceIdentity,
    PhysicalDevice,
    PortOf,
    physical_devices,
    usb_port_of,
)
from adapters.spacemouse.interfaces import (
    ADAPTER,
    HIDRAW_QUEUE_REPORTS,
    SETUP_HINT,
    Drain,
    Listener,
    close_quietly,
    drain_interface,
    open_interfaces,
)
from common.reasons import DropReason, Health

__all__ = [
    "ADAPTER",
    "HIDRAW_QUEUE_REPORTS",
    "SETUP_HINT",
    "SpaceMouseSource",
    "create",
    "enumerate_hid_devices",
]

INSTALL_HINT = (
    "install the Python package with `pip install pyspacemouse` (or the project's `spacemouse` extra) "
    "and the HID library with `apt-get install libhidapi-hidraw0`"
)
HidEnumerator = Callable[[], Sequence[Any]]
"""Returns the HID interfaces present now: objects like ``easyhid.HIDDevice`` (``vendor_id``,
``product_id``, ``path``, ``serial_number``, ``interface_number``, ``open()``, ``read(size)``,
``set_nonblocking()``, ``close()``)."""

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class _Vendor:
    """The lazily imported vendor modules."""

    pyspacemouse: Any
    # What a read raises once the device is gone: easyhid.HIDException, or an OSError.
    hid_errors: tuple[type[BaseException], ...]


def _load_vendor() -> _Vendor:
    try:
        pyspacemouse = importlib.import_module("pyspacemouse")
        easyhid = importlib.import_module("easyhid")
    except (ImportError, OSError) as exc:
        raise AdapterUnavailable(ADAPTER, f"cannot import pyspacemouse ({exc}); {INSTALL_HINT}") from exc
    return _Vendor(pyspacemouse=pyspacemouse, hid_errors=(easyhid.HIDException, OSError))


def enumerate_hid_devices() -> list[Any]:
    """Every HID interface present now, through ``easyhid`` (needs the system library libhidapi-hidraw0).

    Raises:
        AdapterUnavailable: the HID library is missing. ``easyhid`` then falls back to opening the
            process itself, so its import works and only the first call fails (AttributeError).
    """
    try:
        easyhid = importlib.import_module("easyhid")
        return list(easyhid.Enumeration().find())
    except (ImportError, OSError, AttributeError) as exc:
        raise AdapterUnavailable(ADAPTER, f"the HID library is not usable ({exc}); {INSTALL_HINT}") from exc


class _Reading(NamedTuple):
    """A sample and the connection it came from, so that a reconnect never revives an old value."""

    epoch: int
    sample: JoystickSample


class SpaceMouseSource:
    """A SpaceMouse read by a background thread into a latest-value mailbox.

    Args:
        config: the adapter's configuration.
        context: the daemon's clock and services; samples are stamped with ``context.now_s()``.
            ``context.config`` (the daemon's), when given, supplies the rest deadband
            (``inputs.joystick_mapping.deadband``) and the buttons to check (``safety.buttons``).
        enumerate_hid: the HID discovery; None uses ``easyhid`` (the real devices).
        port_of: the USB port of a HID node; None reads sysfs (:func:`usb_port_of`).
        start_reader: start the reader thread in :meth:`open`. False leaves the reading to
            :meth:`poll_once` (tests and replay tools call it step by step).
    """

    def __init__(
        self,
        config: SpaceMouseConfig,
        context: AdapterContext,
        *,
        enumerate_hid: HidEnumerator | None = None,
        port_of: PortOf | None = None,
        start_reader: bool = True,
    ) -> None:
        self._config = config
        self._context = context
        self._enumerate: HidEnumerator = enumerate_hid or enumerate_hid_devices
        self._port_of: PortOf = port_of or usb_port_of
        self._start_reader = start_reader
        daemon_config = context.config
        self._deadband: float = (
            daemon_config.inputs.joystick_mapping.deadband
            if daemon_config is not None
            else JoystickMappingConfig.model_fields["deadband"].default
        )
        # The rotations are part of "at rest" only where they move the arm (the guard's rule).
        self._rotations_count = (
            daemon_config is not None and daemon_config.control.orientation.source == "joystick"
        )
        self._readings: LatestValue[_Reading] = LatestValue()
        self._vendor: _Vendor | None = None
        self._models: dict[tuple[int, int], DeviceModel] = {}
        # Owned by the reader (poll_once); close() touches them only after the reader has stopped.
        self._listeners: list[Listener] = []
        self._speaking: Listener | None = None
        self._identity: DeviceIdentity | None = None
        self._model: DeviceModel | None = None
        self._buttons_untrusted = False
        self._rotation_untrusted = False
        self._rotation_report_id = ROTATION_REPORT_ID  # which report carries the rotations (per model)
        self._trusted: JoystickSample | None = None  # the last sample with a trusted translation
        self._waiting_logged = False
        # Shared with the control loop (latest, health): guarded by _lock.
        self._lock = threading.Lock()
        self._is_open = False
        self._connected = False
        self._spoke = False
        self._connected_at_s = 0.0
        self._translation_untrusted = False
        self._epoch = 0
        self._last_attempt_s = 0.0
        self._last_drop_reason: str | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._reader_failures = 0
        self.reports_processed = 0
        self.reconnect_attempts = 0
        self.unplugs = 0
        self.overruns = 0
        self.device_description = ""

    # ------------------------------------------------------------------ lifecycle

    def open(self) -> None:
        """Find and open the device, check the configured buttons, then start the reader thread.

        Raises:
            AdapterUnavailable: pyspacemouse or libhidapi is missing.
            AdapterInitError: no matching device, it cannot be opened (permissions, spacenavd), or a
                button of ``safety.buttons`` is not one of the device's buttons.
        """
        if self._is_open:
            return
        self._vendor = _load_vendor()
        by_name = supported_models(self._vendor.pyspacemouse, self._config.paired_device)
        name = self._config.device_name
        if name is not None and name not in by_name:
            raise AdapterInitError(ADAPTER, f"unknown device_name {name!r}; known: {sorted(by_name)}")
        wanted = [by_name[name]] if name is not None else list(by_name.values())
        self._models = {(model.vendor_id, model.product_id): model for model in wanted}
        device = self._find_configured()
        self._check_buttons(device.model)
        self._attach(device, self._open_interfaces(device, self._config.interface))
        with self._lock:
            self._is_open = True
        self._stop.clear()
        if self._start_reader:
            self._thread = threading.Thread(target=self._run, name="spacemouse-reader", daemon=True)
            self._thread.start()

    def close(self) -> None:
        """Stop the reader and close the device. Safe to call more than once."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
            self._thread = None
        self._detach()
        with self._lock:
            self._is_open = False
            self._connected = False

    # ------------------------------------------------------------------ the control loop's side

    def latest(self, now_s: float) -> JoystickSample | None:
        """The newest reading of the current connection, or None (nothing yet, or unplugged)."""
        reading = self._readings.get()
        with self._lock:
            current = self._connected and reading is not None and reading.epoch == self._epoch
        return reading.sample if current and reading is not None else None

    def health(self, now_s: float) -> str | None:
        """None while the device works (silence at rest included); else the reason.

        ``"unplugged"``: the device is gone (reconnection to the same device is being tried).
        ``"never_spoke"``: connected for ``never_spoke_after_s`` without one data report.
        ``"overrun"``: the kernel queue was full; the value is unknown until the device reports
        again, and the last trusted one is not at rest. ``"stuck"``: a deflection outside the
        deadband has not been refreshed for ``stuck_timeout_s``. ``"reader_stopped"``: the reader
        thread died. ``"closed"``: :meth:`open` has not been called.
        """
        with self._lock:
            is_open, connected, spoke = self._is_open, self._connected, self._spoke
            connected_at_s, untrusted = self._connected_at_s, self._translation_untrusted
        if not is_open:
            return Health.CLOSED
        if self._thread is not None and not self._thread.is_alive():
            return Health.READER_STOPPED
        if not connected:
            return Health.UNPLUGGED
        if not spoke and now_s - connected_at_s >= self._config.never_spoke_after_s:
            return Health.NEVER_SPOKE
        sample = self.latest(now_s)
        moving = sample is not None and not self._at_rest(sample)
        if untrusted and (sample is None or moving):
            return Health.OVERRUN
        if sample is not None and moving and now_s - sample.receive_time_s > self._config.stuck_timeout_s:
            return Health.STUCK
        return None

    def _at_rest(self, sample: JoystickSample) -> bool:
        if not at_rest(sample.deflection, self._deadband):
            return False
        return not self._rotations_count or at_rest(sample.rotation_deflection, self._deadband)

    @property
    def received(self) -> int:
        """Samples published (one per drain that read data reports)."""
        return self._readings.received

    @property
    def dropped(self) -> int:
        """Reports the parser choked on, full kernel queues, and reader errors that were survived."""
        return self._readings.dropped

    @property
    def last_drop_reason(self) -> str | None:
        """Why the last drop was counted (``unparsable_report``, ``hidraw_queue_full``,
        ``non_finite``, ``reader_error``), None before any."""
        return self._last_drop_reason

    @property
    def button_names(self) -> tuple[str | None, ...]:
        """Name of each index of ``JoystickSample.buttons`` (None: no such key); () before open."""
        return self._model.button_names if self._model is not None else ()

    @property
    def device_identity(self) -> DeviceIdentity | None:
        """The device opened (and reopened after an unplug), None before open."""
        return self._identity

    # ------------------------------------------------------------------ the reader's side

    def poll_once(self) -> int:
        """One reader step without timing: drain the queued reports, or try to reconnect.

        Returns:
            The number of HID reports read.
        """
        if not self._listeners:
            self._maybe_reconnect()
            return 0
        listeners = [self._speaking] if self._speaking is not None else list(self._listeners)
        total = 0
        for listener in listeners:
            drain = self._drain(listener)
            if drain is None:
                return total  # unplugged
            total += drain.reports
            if self._speaking is None and drain.data_ids:
                self._select(listener)
            if listener is self._speaking:
                self._take(drain)
                break
        return total

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self.poll_once()
            except Exception:  # the reader must outlive any surprise; count it and go on
                self._reader_failures += 1
                if self._reader_failures & (self._reader_failures - 1) == 0:  # 1, 2, 4, ...: no log flood
                    logger.exception("spacemouse reader step failed (%d so far)", self._reader_failures)
                self._count_dropped(DropReason.READER_ERROR)
            self._stop.wait(self._config.poll_interval_s)

    def _count_dropped(self, reason: DropReason) -> None:
        self._readings.count_dropped()
        self._last_drop_reason = reason
        dropped = self._readings.dropped
        if dropped & (dropped - 1) == 0:  # 1, 2, 4, ...: said, without a flood
            logger.warning("spacemouse: dropped %d so far; the last: %s", dropped, reason)

    def _drain(self, listener: Listener) -> Drain | None:
        """Read ``listener``'s queue until it is empty; None when the device is gone."""
        vendor = self._vendor
        if vendor is None:
            return None
        try:
            drain = drain_interface(
                listener, vendor.hid_errors, lambda: self._count_dropped(DropReason.UNPARSABLE_REPORT)
            )
        except vendor.hid_errors as exc:
            self._mark_unplugged(str(exc))
            return None
        self.reports_processed += drain.reports
        return drain

    def _take(self, drain: Drain) -> None:
        """Publish what a drain of the speaking interface read, unless it was the kernel's backlog."""
        if drain.data_ids:
            with self._lock:
                self._spoke = True
        if drain.reports >= HIDRAW_QUEUE_REPORTS:
            self._overrun(drain.reports)
            return
        if not drain.data_ids or drain.state is None:
            return
        if TRANSLATION_REPORT_ID in drain.data_ids:
            with self._lock:
                self._translation_untrusted = False
        if BUTTON_REPORT_ID in drain.data_ids:
            self._buttons_untrusted = False
        if self._rotation_report_id in drain.data_ids:
            self._rotation_untrusted = False
        with self._lock:
            translation_untrusted = self._translation_untrusted
        state = drain.state
        trusted = self._trusted
        if translation_untrusted:
            # Only a fresh button state goes out, with the last trusted value and its own stamp.
            if BUTTON_REPORT_ID in drain.data_ids and trusted is not None:
                self._publish(
                    trusted.deflection,
                    _pressed(state.buttons),
                    trusted.receive_time_s,
                    trusted.rotation_deflection,
                )
            return
        deflection = np.array([state.x, state.y, state.z], dtype=np.float64)
        # A rotation not reported since an overrun is unknown: zero until its report comes.
        rotation = (
            np.zeros(3)
            if self._rotation_untrusted
            else np.array([state.roll, state.pitch, state.yaw], dtype=np.float64)
        )
        if not (np.all(np.isfinite(deflection)) and np.all(np.isfinite(rotation))):
            self._count_dropped(DropReason.NON_FINITE)
            return
        if self._buttons_untrusted:
            buttons = trusted.buttons if trusted is not None else (False,) * len(state.buttons)
        else:
            buttons = _pressed(state.buttons)
        # Clipped: full deflection is about raw 350; anything beyond is not a faster request.
        self._trusted = self._publish(
            np.clip(deflection, -1.0, 1.0), buttons, self._context.now_s(), np.clip(rotation, -1.0, 1.0)
        )

    def _overrun(self, reports: int) -> None:
        self.overruns += 1
        self._buttons_untrusted = True
        self._rotation_untrusted = True
        with self._lock:
            self._translation_untrusted = True
        self._count_dropped(DropReason.HIDRAW_QUEUE_FULL)
        logger.warning(
            "spacemouse: %d reports queued at once (the kernel keeps %d, then drops the newest): "
            "not used; waiting for the device to report again",
            reports,
            HIDRAW_QUEUE_REPORTS,
        )

    def _publish(
        self, deflection: Any, buttons: tuple[bool, ...], receive_time_s: float, rotation: Any
    ) -> JoystickSample:
        deflection = np.array(deflection, dtype=np.float64)
        deflection.setflags(write=False)  # one sample is shared by every reader of the mailbox
        rotation = np.array(rotation, dtype=np.float64)
        rotation.setflags(write=False)
        sample = JoystickSample(
            deflection=deflection,
            buttons=buttons,
            receive_time_s=receive_time_s,
            rotation_deflection=rotation,
        )
        with self._lock:
            epoch = self._epoch
        self._readings.put(_Reading(epoch, sample))
        return sample

    # ------------------------------------------------------------------ connection

    def _devices(self) -> list[PhysicalDevice]:
        return physical_devices(self._enumerate(), self._models, self._port_of)

    def _find_configured(self) -> PhysicalDevice:
        devices = self._devices()
        index = self._config.device_index
        if index < len(devices):
            return devices[index]
        what = self._config.device_name or "supported SpaceMouse"
        found = f"no {what} found" if not devices else f"{len(devices)} {what} found, none at index {index}"
        raise AdapterInitError(ADAPTER, f"{found}; {SETUP_HINT}")

    def _check_buttons(self, model: DeviceModel) -> None:
        """Refuse to start when a configured safety button is a key this device does not have."""
        daemon_config = self._context.config
        if daemon_config is None:
            return
        configured: dict[str, int | None] = daemon_config.safety.buttons.model_dump()
        missing = unknown_buttons(model, configured)
        if missing:
            raise AdapterInitError(
                ADAPTER,
                f"safety.buttons {', '.join(missing)}: {model.name} has no such button "
                f"(its buttons by index: {model.describe_buttons()})",
            )

    def _open_interfaces(self, device: PhysicalDevice, only: int | None) -> list[Listener]:
        vendor = self._vendor
        if vendor is None:
            raise AdapterInitError(ADAPTER, "open() loads pyspacemouse before any connection")
        return open_interfaces(vendor.pyspacemouse, (RuntimeError, *vendor.hid_errors), device, only)

    def _attach(self, device: PhysicalDevice, listeners: list[Listener]) -> None:
        self._listeners = listeners
        self._model = device.model
        self._rotation_report_id = _rotation_report_id(device.model)
        self._rotation_untrusted = False
        # One interface: nothing to choose. Several: the first that sends a data report speaks.
        self._speaking = listeners[0] if len(listeners) == 1 else None
        remembered = self._identity.interface if self._identity is not None else None
        self._identity = device.identity(self._speaking.number if self._speaking is not None else remembered)
        self._buttons_untrusted = False
        self._trusted = None
        self._waiting_logged = False
        self.device_description = device.describe()
        with self._lock:
            self._epoch += 1
            self._connected = True
            self._spoke = False
            self._translation_untrusted = False
            self._connected_at_s = self._context.now_s()

    def _select(self, listener: Listener) -> None:
        """``listener``'s interface spoke: keep it, close the silent ones."""
        self._speaking = listener
        for other in self._listeners:
            if other is not listener:
                close_quietly(other.mouse)
        self._listeners = [listener]
        if self._identity is not None:
            identity = self._identity
            self._identity = DeviceIdentity(
                identity.vendor_id, identity.product_id, identity.serial, identity.port, identity.paths,
                listener.number,
            )  # fmt: skip
        self.device_description += f", reading interface {listener.number}"
        logger.info("spacemouse: %s", self.device_description)

    def _detach(self) -> None:
        listeners, self._listeners, self._speaking = self._listeners, [], None
        for listener in listeners:
            close_quietly(listener.mouse)

    def _mark_unplugged(self, reason: str) -> None:
        logger.warning(
            "spacemouse unplugged (%s); retrying every %.1f s", reason, self._config.reconnect_interval_s
        )
        with self._lock:
            self._connected = False  # first: the loop stops getting the old deflection at once
            self._last_attempt_s = self._context.now_s()
        self._detach()
        self.unplugs += 1

    def _maybe_reconnect(self) -> None:
        now_s = self._context.now_s()
        with self._lock:
            if not self._is_open or now_s - self._last_attempt_s < self._config.reconnect_interval_s:
                return
            self._last_attempt_s = now_s
        identity = self._identity
        if identity is None:
            return
        self.reconnect_attempts += 1
        try:
            devices = self._devices()
            same = [device for device in devices if identity.matches(device)]
            if not same:
                if devices and not self._waiting_logged:
                    self._waiting_logged = True
                    logger.warning(
                        "spacemouse: waiting for the device that was unplugged; not attaching to %s "
                        "(restart the daemon to use another device)",
                        "; ".join(device.describe() for device in devices),
                    )
                return
            only = self._config.interface if self._config.interface is not None else identity.interface
            listeners = self._open_interfaces(same[0], only)
        except AdapterError as exc:
            logger.debug("spacemouse reconnection failed: %s", exc)
            return
        self._attach(same[0], listeners)
        logger.warning("spacemouse reconnected: %s", self.device_description)


def _rotation_report_id(model: DeviceModel) -> int:
    """The report that carries the model's rotations: 2 on the Compact, 1 (with the translation) on a
    Wireless or a Pro (pyspacemouse's table)."""
    roll = model.info.mappings.get("roll")
    return int(roll.channel) if roll is not None else ROTATION_REPORT_ID


def _pressed(buttons: Sequence[object]) -> tuple[bool, ...]:
    return tuple(bool(button) for button in buttons)


def create(config: SpaceMouseConfig, context: AdapterContext) -> SpaceMouseSource:
    """Registry factory: a SpaceMouse source on the real HID devices (opened by ``open()``)."""
    return SpaceMouseSource(config, context)
