"""A stand-in for the lowest HID layer under pyspacemouse: what ``easyhid`` would hand it.

:class:`StandInHidDevice` behaves like one ``easyhid.HIDDevice`` (one hidraw node) on Linux: ``read(size)``
gives one queued input report per call (report id first, zero-padded to ``size`` as easyhid's buffer
is), an empty bytearray when nothing is queued (non-blocking), and raises ``HIDException`` once the
device has been unplugged (hidapi's ``hid_read`` returns -1) or when it is not open. Like the kernel's
hidraw queue it holds at most :data:`KERNEL_QUEUE_REPORTS` reports and drops each NEW report while it
is full, so after a reader stall it holds the oldest ones.

:class:`StandInSpaceMouse` is one physical device: its interfaces as enumeration lists them, the one
its reports come out of, and its own report layout, as public captures show them:

- SpaceMouse Compact (256f:c635): report 1 translation and report 2 rotation (three int16 LE each,
  7 bytes), report 3 buttons ``03 bb 00`` (bit 0 left, bit 1 right). One interface.
- SpaceMouse Wireless, cabled (256f:c62e) or through its original receiver (256f:c62f): one 13-byte
  report 1 (translation, then rotation), buttons ``03 bb 00``. One interface.
- SpaceMouse Pro Wireless through its receiver (256f:c632): 13-byte report 1, buttons as a 6-byte
  little-endian bitmask ``03 b0 b1 b2 b3 b4 b5`` (bit i = HID usage i + 1: 0 menu, 1 fit, 12 key 1...).
- The Universal Receiver (256f:c652): five interfaces with the same ids and no serial number;
  interface 0 is listed twice (two top-level collections, one node). A paired Wireless speaks on
  interface 1 with the Wireless's reports, a paired Pro Wireless on interface 0 with the Pro's;
  the other interfaces never say anything.

:class:`StandInHidBus` lists what is plugged in, as ``easyhid.Enumeration().find()`` does, and knows
the USB port of each node (what sysfs gives the adapter on Linux); replugging yields new device
objects with new nodes, as a new enumeration does.
"""

from __future__ import annotations

import itertools
import struct
import threading
from collections import deque
from collections.abc import Iterable

from easyhid import HIDException

VENDOR_ID = 0x256F
COMPACT_VENDOR_ID = VENDOR_ID
COMPACT_PRODUCT_ID = 0xC635
WIRELESS_PRODUCT_ID = 0xC62E
WIRELESS_RECEIVER_PRODUCT_ID = 0xC62F
PRO_WIRELESS_RECEIVER_PRODUCT_ID = 0xC632
UNIVERSAL_RECEIVER_PRODUCT_ID = 0xC652
KERNEL_QUEUE_REPORTS = 63
"""Linux hidraw: a ring of HIDRAW_BUFFER_SIZE = 64 reports per open node with one slot kept empty;
``hidraw_report_event`` skips a new report while the ring is full."""


def translation_report(x: int, y: int, z: int) -> bytes:
    """Compact report 1: translation, three int16 little-endian, raw HID axes (+x right, +y toward
    the user, +z down)."""
    return struct.pack("<Bhhh", 1, x, y, z)


def rotation_report(rx: int, ry: int, rz: int) -> bytes:
    """Compact report 2: rotation, three int16 little-endian, raw HID axes."""
    return struct.pack("<Bhhh", 2, rx, ry, rz)


def motion_report(x: int, y: int, z: int, rx: int = 0, ry: int = 0, rz: int = 0) -> bytes:
    """Wireless / Pro report 1 (13 bytes): translation then rotation, int16 little-endian, raw HID axes."""
    return struct.pack("<Bhhhhhh", 1, x, y, z, rx, ry, rz)


def button_report(left: bool = False, right: bool = False) -> bytes:
    """Compact / Wireless report 3: ``03 bb 00``, bit 0 = left, bit 1 = right."""
    return bytes([3, (1 if left else 0) | (2 if right else 0), 0])


def pro_button_report(*indices: int) -> bytes:
    """Pro report 3: a 6-byte little-endian bitmask, bit i set for each pressed index (HID usage - 1)."""
    mask = 0
    for index in indices:
        mask |= 1 << index
    return bytes([3]) + mask.to_bytes(6, "little")


class StandInHidDevice:
    """One HID interface (one hidraw node), as ``easyhid.HIDDevice`` presents it."""

    def __init__(
        self,
        path: str = "hidraw-standin-0",
        vendor_id: int = COMPACT_VENDOR_ID,
        product_id: int = COMPACT_PRODUCT_ID,
        *,
        serial_number: str = "AB12",
        product_string: str = "SpaceMouse Compact",
        interface_number: int = 0,
        usage_page: int = 1,
        usage: int = 8,
        refuse_open: bool = False,
        pad_to_buffer: bool = True,
    ) -> None:
        self.path = path
        self.vendor_id = vendor_id
        self.product_id = product_id
        self.release_number = 0x0437
        self.manufacturer_string = "3Dconnexion"
        self.product_string = product_string
        self.serial_number = serial_number
        self.usage_page = usage_page
        self.usage = usage
        self.interface_number = interface_number
        self.refuse_open = refuse_open  # as hid_open_path fails without read/write permission
        self.pad_to_buffer = pad_to_buffer  # False: hand out the report's own bytes only
        self.nonblocking = False
        self.opened = 0
        self.closed = 0
        self.kernel_dropped = 0  # reports the full queue did not take
        self._is_open = False
        self._plugged = True
        self._pending: deque[bytes] = deque()
        self._lock = threading.Lock()

    # -- what the test does to the device

    def send(self, *reports: bytes) -> None:
        """The device emits these input reports: queued by the kernel while open, until read."""
        with self._lock:
            for report in reports:
                if not self._is_open:
                    continue  # nobody has the node open: the kernel keeps nothing
                if len(self._pending) >= KERNEL_QUEUE_REPORTS:
                    self.kernel_dropped += 1
                    continue
                self._pending.append(report)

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
            with self._lock:
                self._is_open = False
                self._pending.clear()  # the kernel frees the queue of a closed node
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


_NODES = itertools.count()


class StandInSpaceMouse:
    """One physical SpaceMouse (or receiver with its paired device); build it with the functions below.

    Args:
        interfaces: its HID interfaces, one node each.
        speaking: the interface its reports come out of (None: it says nothing, a receiver whose
            device is switched off).
        layout: ``compact`` (reports 1 and 2), ``wireless`` (one report 1, two buttons) or ``pro``
            (one report 1, a 6-byte button bitmask).
        listed_twice: interfaces enumeration lists once more (a node with two top-level collections).
    """

    def __init__(
        self,
        interfaces: list[StandInHidDevice],
        speaking: StandInHidDevice | None,
        layout: str,
        listed_twice: Iterable[StandInHidDevice] = (),
    ) -> None:
        self.interfaces = interfaces
        self.speaking = speaking
        self.layout = layout
        self.listed_twice = list(listed_twice)

    @property
    def entries(self) -> list[StandInHidDevice]:
        """What enumeration lists for this device, in order."""
        entries: list[StandInHidDevice] = []
        for interface in self.interfaces:
            entries.append(interface)
            entries.extend(entry for entry in self.listed_twice if entry is interface)
        return entries

    def send(self, *reports: bytes) -> None:
        if self.speaking is not None:
            self.speaking.send(*reports)

    def push(self, x: int, y: int, z: int) -> None:
        """One report of the translation (raw HID axes: +x right, +y toward the user, +z down)."""
        self.send(translation_report(x, y, z) if self.layout == "compact" else motion_report(x, y, z))

    def press(self, *indices: int) -> None:
        """One button report with exactly these indices pressed (0 left / menu, 1 right / fit, ...)."""
        if self.layout == "pro":
            self.send(pro_button_report(*indices))
        else:
            self.send(button_report(left=0 in indices, right=1 in indices))

    def unplug(self) -> None:
        for interface in self.interfaces:
            interface.unplug()


def _node(name: str) -> str:
    return f"hidraw-standin-{name}-{next(_NODES)}"


def compact(serial: str = "AB12") -> StandInSpaceMouse:
    node = StandInHidDevice(_node("compact"), serial_number=serial)
    return StandInSpaceMouse([node], node, "compact")


def wireless(serial: str = "WL01", product_id: int = WIRELESS_PRODUCT_ID) -> StandInSpaceMouse:
    """A SpaceMouse Wireless on its cable (c62e) or through its original receiver (c62f)."""
    name = "SpaceMouse Wireless" if product_id == WIRELESS_PRODUCT_ID else "SpaceMouse Wireless Receiver"
    node = StandInHidDevice(
        _node("wireless"), VENDOR_ID, product_id, serial_number=serial, product_string=name
    )
    return StandInSpaceMouse([node], node, "wireless")


def pro_wireless(serial: str = "PW01") -> StandInSpaceMouse:
    """A SpaceMouse Pro Wireless through its own receiver (c632)."""
    node = StandInHidDevice(
        _node("prowireless"),
        VENDOR_ID,
        PRO_WIRELESS_RECEIVER_PRODUCT_ID,
        serial_number=serial,
        product_string="SpaceMouse Pro Wireless Receiver",
    )
    return StandInSpaceMouse([node], node, "pro")


def universal_receiver(paired: str | None = "wireless") -> StandInSpaceMouse:
    """The Universal Receiver (c652) with a ``wireless`` or ``pro_wireless`` paired (None: switched off)."""
    interfaces = [
        StandInHidDevice(
            _node(f"receiver-if{number}"),
            VENDOR_ID,
            UNIVERSAL_RECEIVER_PRODUCT_ID,
            serial_number="",
            product_string="3Dconnexion Universal Receiver",
            interface_number=number,
            usage_page=1 if number == 0 else 0xFF0A,
            usage=8 if number == 0 else 1,
        )
        for number in range(5)
    ]
    speaking = {"wireless": interfaces[1], "pro_wireless": interfaces[0], None: None}[paired]
    layout = "pro" if paired == "pro_wireless" else "wireless"
    return StandInSpaceMouse(interfaces, speaking, layout, listed_twice=[interfaces[0]])


class StandInHidBus:
    """The HID devices plugged in now; ``enumerate`` stands for ``easyhid.Enumeration().find()`` and
    ``port_of`` for the adapter's sysfs lookup of a node's USB port."""

    def __init__(self, *devices: StandInHidDevice | StandInSpaceMouse) -> None:
        self._devices: list[tuple[StandInSpaceMouse, str]] = []
        self._ports = itertools.count(1)
        self.enumerations = 0
        self._lock = threading.Lock()
        for device in devices:
            self.plug(device)

    @staticmethod
    def _physical(device: StandInHidDevice | StandInSpaceMouse) -> StandInSpaceMouse:
        if isinstance(device, StandInSpaceMouse):
            return device
        return StandInSpaceMouse([device], device, "compact")

    def plug(
        self, device: StandInHidDevice | StandInSpaceMouse, port: str | None = None
    ) -> StandInHidDevice | StandInSpaceMouse:
        """Plug ``device`` into USB ``port`` (None: the next free one, ``1-1``, ``1-2``...)."""
        with self._lock:
            self._devices.append((self._physical(device), port or f"1-{next(self._ports)}"))
        return device

    def unplug(self, device: StandInHidDevice | StandInSpaceMouse) -> None:
        with self._lock:
            for index, (physical, _) in enumerate(self._devices):
                if physical is device or device in physical.interfaces:
                    physical.unplug()
                    del self._devices[index]
                    return
        raise ValueError("not plugged in")

    def enumerate(self) -> list[StandInHidDevice]:
        with self._lock:
            self.enumerations += 1
            return [entry for physical, _ in self._devices for entry in physical.entries]

    def port_of(self, path: str) -> str | None:
        with self._lock:
            for physical, port in self._devices:
                if any(interface.path == path for interface in physical.interfaces):
                    return port
        return None
