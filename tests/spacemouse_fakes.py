"""A stand-in for the lowest HID layer under pyspacemouse: what ``easyhid`` would hand it.

:class:`StandInHidDevice` behaves like ``easyhid.HIDDevice`` on Linux hidraw: ``read(size)`` gives
one queued input report per call (report id first, zero-padded to ``size`` as easyhid's buffer
is), an empty bytearray when nothing is queued (non-blocking), and raises ``HIDException`` once
the device has been unplugged (hidapi's ``hid_read`` returns -1) or when it is not open. A
:class:`StandInHidBus` lists the devices plugged in, as ``easyhid.Enumeration().find()`` does;
replugging yields a new device object, as a new enumeration does.

The report builders write real SpaceMouse Compact (VID 0x256F, PID 0xC635) input reports, in the
raw HID axes: +x right, +y toward the user, +z down (pressing the cap).
"""

from __future__ import annotations

import struct
import threading
from collections import deque

from easyhid import HIDException

COMPACT_VENDOR_ID = 0x256F
COMPACT_PRODUCT_ID = 0xC635


def translation_report(x: int, y: int, z: int) -> bytes:
    """Report id 1: translation, three int16 little-endian, raw HID axes."""
    return struct.pack("<Bhhh", 1, x, y, z)


def rotation_report(rx: int, ry: int, rz: int) -> bytes:
    """Report id 2: rotation, three int16 little-endian, raw HID axes."""
    return struct.pack("<Bhhh", 2, rx, ry, rz)


def button_report(left: bool = False, right: bool = False) -> bytes:
    """Report id 3: buttons, bit 0 = left, bit 1 = right."""
    return bytes([3, (1 if left else 0) | (2 if right else 0)])


class StandInHidDevice:
    """One HID interface, as ``easyhid.HIDDevice`` presents it (attributes filled by enumeration)."""

    def __init__(
        self,
        path: str = "hidraw-standin-0",
        vendor_id: int = COMPACT_VENDOR_ID,
        product_id: int = COMPACT_PRODUCT_ID,
        *,
        refuse_open: bool = False,
        pad_to_buffer: bool = True,
    ) -> None:
        self.path = path
        self.vendor_id = vendor_id
        self.product_id = product_id
        self.release_number = 0x0437
        self.manufacturer_string = "3Dconnexion"
        self.product_string = "SpaceMouse Compact"
        self.serial_number = "AB12"
        self.usage_page = 1
        self.usage = 8
        self.interface_number = 0
        self.refuse_open = refuse_open  # as hid_open_path fails without read/write permission
        self.pad_to_buffer = pad_to_buffer  # False: hand out the report's own bytes only
        self.nonblocking = False
        self.opened = 0
        self.closed = 0
        self._is_open = False
        self._plugged = True
        self._pending: deque[bytes] = deque()
        self._lock = threading.Lock()

    # -- what the test does to the device

    def send(self, *reports: bytes) -> None:
        """The device emits these input reports (queued by the kernel until read)."""
        with self._lock:
            self._pending.extend(reports)

    def unplug(self) -> None:
        with self._lock:
            self._plugged = False

    @property
    def pending(self) -> int:
        with self._lock:
            return len(self._pending)

    # -- the easyhid.HIDDevice interface that pyspacemouse uses

    def open(self) -> None:
        if self._is_open:
            raise HIDException("Failed to open device: HIDDevice already open")
        if self.refuse_open or not self._plugged:
            raise HIDException("Failed to open device")
        self._is_open = True
        self.opened += 1

    def close(self) -> None:
        if self._is_open:
            self._is_open = False
            self.closed += 1

    def is_open(self) -> bool:
        return self._is_open

    def set_nonblocking(self, enable_nonblocking: bool) -> None:
        if not self._is_open:
            raise HIDException("HIDDevice not open")
        if type(enable_nonblocking) is not bool:  # easyhid insists on a bool
            raise TypeError
        self.nonblocking = enable_nonblocking

    def read(self, size: int = 64, timeout: int | None = None) -> bytearray:
        if not self._is_open:
            raise HIDException("HIDDevice not open")
        with self._lock:
            if not self._plugged:
                raise HIDException("Failed to read from HID device: -1")
            if not self._pending:
                return bytearray([])
            report = self._pending.popleft()
        # hidraw truncates a report to the buffer; easyhid returns its whole zeroed buffer.
        data = bytearray(report[:size])
        return data.ljust(size, b"\x00") if self.pad_to_buffer else data

    def write(self, data: bytes, report_id: int = 0) -> int:
        if not self._is_open:
            raise HIDException("HIDDevice not open")
        return len(data) + 1


class StandInHidBus:
    """The HID devices plugged in now; ``enumerate`` stands for ``easyhid.Enumeration().find()``."""

    def __init__(self, *devices: StandInHidDevice) -> None:
        self._devices = list(devices)
        self.enumerations = 0
        self._lock = threading.Lock()

    def plug(self, device: StandInHidDevice) -> StandInHidDevice:
        with self._lock:
            self._devices.append(device)
        return device

    def unplug(self, device: StandInHidDevice) -> None:
        device.unplug()
        with self._lock:
            self._devices.remove(device)

    def enumerate(self) -> list[StandInHidDevice]:
        with self._lock:
            self.enumerations += 1
            return list(self._devices)
