"""The 3Dconnexion SpaceMouse as a :class:`~adapters.base.JoystickSource` (translations only).

Reports are parsed by ``pyspacemouse``'s own ``SpaceMouseDevice`` over an ``easyhid`` HID device.
The adapter composes the two itself instead of calling ``pyspacemouse.open()``: the HID
enumeration is then a seam (tests hand in a stand-in device, so no ``libhidapi`` is needed to
check the parsing end to end), nothing is printed to stdout, and a missing ``device_index`` is an
error instead of a silent fallback to the first device.

Axes: the deflection is in the device's own axes, ``pyspacemouse.AxisConvention.HID_Z_UP``:
right-handed, +x to the right, +y away from the user (forward), +z up (pulling the cap), each
raw int16 / 350, clipped to -1..1. The raw HID axes are +x right, +y toward the user, +z down;
HID_Z_UP negates y and z. The daemon maps these axes to W and applies gain and deadband.

Timing: ``pyspacemouse``'s ``read()`` parses at most one HID report per call and bumps the
state's ``t`` when it did, so the reader thread drains until ``t`` stops moving, every
``poll_interval_s``. A drain that processed any report publishes one sample stamped with
``context.now_s()``; a repeated identical report still refreshes the stamp (a held deflection is
repeated about every 8 ms), so freshness means "the device said so recently".

Unplug: on Linux hidraw, ``hid_read`` returns -1 once the device is gone, ``easyhid`` raises
``HIDException`` and ``pyspacemouse`` lets it through (it returns its cached state, with ``t``
frozen, only once the device has been closed). The adapter then closes the device, reports
``"unplugged"``, stops handing out the old deflection and retries at most once per
``reconnect_interval_s``.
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
from adapters.registry import AdapterContext
from adapters.spacemouse.config import SpaceMouseConfig

ADAPTER = "spacemouse"
# The value of pyspacemouse.AxisConvention.HID_Z_UP: x right, y forward (away from the user), z up.
AXIS_CONVENTION = "hid_z_up"
# A drain stops after this many reports even if more are queued; the next poll goes on. The
# Compact sends about 250 reports/s, so at 1 ms polling a pass sees one or two.
MAX_REPORTS_PER_POLL = 256

INSTALL_HINT = (
    "install the Python package with `pip install pyspacemouse` (or the project's `spacemouse` extra) "
    "and the HID library with `apt-get install libhidapi-hidraw0`"
)
SETUP_HINT = (
    "is the SpaceMouse plugged in and readable? Install the udev rule "
    "(scripts/99-spacemouse.rules into /etc/udev/rules.d/, then "
    "`udevadm control --reload-rules && udevadm trigger` and replug), "
    "and stop `spacenavd` if it holds the device"
)

HidEnumerator = Callable[[], Sequence[Any]]
"""Returns the HID devices present now: objects like ``easyhid.HIDDevice`` (``vendor_id``,
``product_id``, ``path``, ``open()``, ``read(size)``, ``set_nonblocking()``, ``close()``)."""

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
    """Every HID device present now, through ``easyhid`` (needs the system library libhidapi-hidraw0).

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
        enumerate_hid: the HID discovery; None uses ``easyhid`` (the real devices).
        start_reader: start the reader thread in :meth:`open`. False leaves the reading to
            :meth:`poll_once` (tests and replay tools call it step by step).
    """

    def __init__(
        self,
        config: SpaceMouseConfig,
        context: AdapterContext,
        *,
        enumerate_hid: HidEnumerator | None = None,
        start_reader: bool = True,
    ) -> None:
        self._config = config
        self._context = context
        self._enumerate: HidEnumerator = enumerate_hid or enumerate_hid_devices
        self._start_reader = start_reader
        self._readings: LatestValue[_Reading] = LatestValue()
        self._vendor: _Vendor | None = None
        # Owned by the reader (poll_once); close() touches it only after the reader has stopped.
        self._mouse: Any = None
        self._last_t: float = -1.0
        # Shared with the control loop (latest, health): guarded by _lock.
        self._lock = threading.Lock()
        self._is_open = False
        self._connected = False
        self._epoch = 0
        self._last_attempt_s = 0.0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._reader_failures = 0
        self.reports_processed = 0
        self.reconnect_attempts = 0
        self.unplugs = 0
        self.device_description = ""

    # ------------------------------------------------------------------ lifecycle

    def open(self) -> None:
        """Find and open the device, then start the reader thread.

        Raises:
            AdapterUnavailable: pyspacemouse or libhidapi is missing.
            AdapterInitError: no matching device, or it cannot be opened (permissions, spacenavd).
        """
        if self._is_open:
            return
        self._vendor = _load_vendor()
        self._attach(self._connect())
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

        ``"unplugged"``: the device is gone (reconnection is being tried). ``"stuck"``: a non-zero
        deflection has not been refreshed for ``stuck_timeout_s``. ``"reader_stopped"``: the
        reader thread died. ``"closed"``: :meth:`open` has not been called.
        """
        with self._lock:
            is_open, connected = self._is_open, self._connected
        if not is_open:
            return "closed"
        if self._thread is not None and not self._thread.is_alive():
            return "reader_stopped"
        if not connected:
            return "unplugged"
        sample = self.latest(now_s)
        if (
            sample is not None
            and bool(np.any(sample.deflection != 0.0))
            and now_s - sample.receive_time_s > self._config.stuck_timeout_s
        ):
            return "stuck"
        return None

    @property
    def received(self) -> int:
        """Samples published (one per drain that processed reports)."""
        return self._readings.received

    @property
    def dropped(self) -> int:
        """Reports the parser choked on, and reader errors that were survived."""
        return self._readings.dropped

    # ------------------------------------------------------------------ the reader's side

    def poll_once(self) -> int:
        """One reader step without timing: drain the queued reports, or try to reconnect.

        Returns:
            The number of HID reports processed.
        """
        if self._mouse is None:
            self._maybe_reconnect()
            return 0
        return self._drain()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self.poll_once()
            except Exception:  # the reader must outlive any surprise; count it and go on
                self._reader_failures += 1
                if self._reader_failures & (self._reader_failures - 1) == 0:  # 1, 2, 4, ...: no log flood
                    logger.exception("spacemouse reader step failed (%d so far)", self._reader_failures)
                self._readings.count_dropped()
            self._stop.wait(self._config.poll_interval_s)

    def _drain(self) -> int:
        mouse, vendor = self._mouse, self._vendor
        if vendor is None:
            return 0
        processed = 0
        state: Any = None
        for _ in range(MAX_REPORTS_PER_POLL):
            try:
                if not mouse.connected:
                    raise OSError("device closed")
                state = mouse.read()
            except vendor.hid_errors as exc:
                self._mark_unplugged(str(exc))
                return 0
            except Exception:  # a report the parser chokes on: drop it, keep draining
                self._readings.count_dropped()
                continue
            t = state.t
            if t is None or t == self._last_t:
                break
            self._last_t = t
            processed += 1
        if processed:
            self._publish(state)
            self.reports_processed += processed
        return processed

    def _publish(self, state: Any) -> None:
        deflection = np.array([state.x, state.y, state.z], dtype=np.float64)
        if not np.all(np.isfinite(deflection)):
            self._readings.count_dropped()
            return
        # Clipped: full deflection is about raw 350; anything beyond is not a faster request.
        deflection = np.clip(deflection, -1.0, 1.0)
        deflection.setflags(write=False)  # one sample is shared by every reader of the mailbox
        sample = JoystickSample(
            deflection=deflection,
            buttons=tuple(bool(button) for button in state.buttons),
            receive_time_s=self._context.now_s(),
        )
        with self._lock:
            epoch = self._epoch
        self._readings.put(_Reading(epoch, sample))

    # ------------------------------------------------------------------ connection

    def _connect(self) -> Any:
        """Find the configured device and open it through pyspacemouse's parser (HID_Z_UP axes)."""
        vendor = self._vendor
        if vendor is None:
            raise AdapterInitError(ADAPTER, "open() loads pyspacemouse before any connection")
        pyspacemouse = vendor.pyspacemouse
        specs: dict[str, Any] = pyspacemouse.get_device_specs()
        name = self._config.device_name
        if name is not None and name not in specs:
            raise AdapterInitError(ADAPTER, f"unknown device_name {name!r}; known: {sorted(specs)}")
        wanted = [specs[name]] if name is not None else list(specs.values())
        matches: list[tuple[Any, Any]] = []
        seen_paths: set[Any] = set()
        for hid_device in self._enumerate():
            # hidraw lists one entry per usage pair of the same node: count each node once.
            path = getattr(hid_device, "path", id(hid_device))
            for spec in wanted:
                ids = (hid_device.vendor_id, hid_device.product_id)
                if ids == (spec.vendor_id, spec.product_id) and path not in seen_paths:
                    seen_paths.add(path)
                    matches.append((hid_device, spec))
        index = self._config.device_index
        if index >= len(matches):
            what = name or "supported SpaceMouse"
            found = (
                f"no {what} found" if not matches else f"{len(matches)} {what} found, none at index {index}"
            )
            raise AdapterInitError(ADAPTER, f"{found}; {SETUP_HINT}")
        hid_device, spec = matches[index]
        info = pyspacemouse.apply_axis_convention(spec, pyspacemouse.AxisConvention(AXIS_CONVENTION))
        mouse = pyspacemouse.SpaceMouseDevice(info=info, device=hid_device)
        open_errors: tuple[type[BaseException], ...] = (RuntimeError, *vendor.hid_errors)
        try:
            mouse.open()  # wraps easyhid's HIDException into RuntimeError
            hid_device.set_nonblocking(True)
        except open_errors as exc:
            _close_quietly(mouse)
            raise AdapterInitError(ADAPTER, f"cannot open {spec.name} ({exc}); {SETUP_HINT}") from exc
        return mouse

    def _attach(self, mouse: Any) -> None:
        self._mouse = mouse
        # pyspacemouse's state starts at t = -1.0: no report parsed yet.
        self._last_t = -1.0
        self.device_description = str(mouse.describe_connection())
        with self._lock:
            self._epoch += 1
            self._connected = True

    def _detach(self) -> None:
        mouse, self._mouse = self._mouse, None
        if mouse is not None:
            _close_quietly(mouse)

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
        self.reconnect_attempts += 1
        try:
            mouse = self._connect()
        except AdapterError as exc:
            logger.debug("spacemouse reconnection failed: %s", exc)
            return
        self._attach(mouse)
        logger.warning("spacemouse reconnected: %s", self.device_description)


def _close_quietly(mouse: Any) -> None:
    try:
        mouse.close()
    except Exception:  # closing a device that vanished may fail; it is gone either way
        logger.debug("closing the spacemouse failed", exc_info=True)


def create(config: SpaceMouseConfig, context: AdapterContext) -> SpaceMouseSource:
    """Registry factory: a SpaceMouse source on the real HID devices (opened by ``open()``)."""
    return SpaceMouseSource(config, context)
