"""The SpaceMouse adapter, end to end through pyspacemouse's own report parser.

Only the lowest HID layer is a stand-in (tests/kit/spacemouse_fakes.py: what easyhid would return),
so real SpaceMouse Compact report bytes go through pyspacemouse's ``SpaceMouseDevice`` and the
adapter's drain and health logic. Health timing runs on a simulated clock; the thread tests wait
for the reader with a short bounded poll. No libhidapi is needed.
"""

from __future__ import annotations

import ctypes.util
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose
from pydantic import ValidationError

pytest.importorskip("pyspacemouse", reason="the spacemouse extra is not installed (pip install pyspacemouse)")

import pyspacemouse
from kit.realtime import wait_until
from kit.spacemouse_fakes import (
    KERNEL_QUEUE_REPORTS,
    StandInHidBus,
    StandInHidDevice,
    button_report,
    compact,
    rotation_report,
    translation_report,
    universal_receiver,
)

from adapters.base import AdapterInitError, AdapterUnavailable, JoystickSource
from adapters.registry import AdapterContext
from adapters.spacemouse.config import SpaceMouseConfig
from adapters.spacemouse.device import SpaceMouseSource, create
from adapters.spacemouse.devices import supported_models
from adapters.spacemouse.discovery import physical_devices, usb_port_of
from daemon.clock import SimulatedClock
from daemon.config.models import Config

REPO = Path(__file__).resolve().parents[1]


class Rig:
    """A stand-in bus with one Compact, a simulated clock and an adapter on them."""

    def __init__(
        self,
        *,
        start_reader: bool,
        device: StandInHidDevice | None = None,
        daemon_config: Config | None = None,
        **config: object,
    ) -> None:
        self.clock = SimulatedClock(start_s=100.0)
        self.device = device or StandInHidDevice()
        self.bus = StandInHidBus(self.device)
        self.config = SpaceMouseConfig.model_validate(config)
        self.source = SpaceMouseSource(
            self.config,
            AdapterContext(now_s=self.clock.now, config=daemon_config),
            enumerate_hid=self.bus.enumerate,
            port_of=self.bus.port_of,
            start_reader=start_reader,
        )

    def now(self) -> float:
        return self.clock.now()

    def send_and_drain(self, *reports: bytes) -> int:
        self.device.send(*reports)
        return self.source.poll_once()


@pytest.fixture
def rig() -> Iterator[Rig]:
    rig = Rig(start_reader=False)
    rig.source.open()
    yield rig
    rig.source.close()


@pytest.fixture
def threaded() -> Iterator[Rig]:
    rig = Rig(start_reader=True)
    rig.source.open()
    yield rig
    rig.source.close()


# ---------------------------------------------------------------- report bytes -> deflection, buttons


def test_translation_report_gives_hid_z_up_deflection(rig: Rig) -> None:
    # Raw HID: right, toward the user, pressed down. HID_Z_UP: x right, y forward, z up.
    assert rig.send_and_drain(translation_report(350, 175, 350)) == 1
    sample = rig.source.latest(rig.now())
    assert sample is not None
    assert_allclose(sample.deflection, [1.0, -0.5, -1.0])
    assert sample.buttons == (False, False)
    assert sample.receive_time_s == rig.now()
    assert rig.device.nonblocking  # opened as pyspacemouse.open() would


def test_pull_up_and_push_away_are_positive(rig: Rig) -> None:
    rig.send_and_drain(translation_report(-70, -350, -35))
    sample = rig.source.latest(rig.now())
    assert sample is not None
    assert_allclose(sample.deflection, [-0.2, 1.0, 0.1])


@pytest.mark.parametrize(
    ("left", "right", "expected"),
    [
        (True, False, (True, False)),
        (False, True, (False, True)),
        (True, True, (True, True)),
        (False, False, (False, False)),
    ],
)
def test_both_buttons_are_exposed(rig: Rig, left: bool, right: bool, expected: tuple[bool, bool]) -> None:
    rig.send_and_drain(translation_report(35, 0, 0), button_report(left=left, right=right))
    sample = rig.source.latest(rig.now())
    assert sample is not None
    assert sample.buttons == expected
    assert_allclose(sample.deflection, [0.1, 0.0, 0.0])  # a button report leaves the translation alone


def test_rotation_report_gives_right_handed_turns_about_the_hid_z_up_axes(rig: Rig) -> None:
    # Raw HID (z down, y toward the user): Rx, Ry, Rz. HID_Z_UP: roll about +x, pitch about +y (away),
    # yaw about +z (up), so the raw Ry and Rz change sign, as the y and z translations do.
    rig.send_and_drain(translation_report(0, 0, -175))
    rig.clock.advance(0.008)
    rig.send_and_drain(rotation_report(350, 175, -70))
    sample = rig.source.latest(rig.now())
    assert sample is not None
    assert_allclose(sample.rotation_deflection, [1.0, -0.5, 0.2])
    assert_allclose(sample.deflection, [0.0, 0.0, 0.5])  # a rotation report leaves the translation alone
    assert sample.receive_time_s == rig.now()  # and refreshes the stamp
    assert not sample.rotation_deflection.flags.writeable  # shared by every reader of the mailbox


def test_a_translation_report_leaves_the_rotation_alone_and_rotations_clip(rig: Rig) -> None:
    rig.send_and_drain(rotation_report(-700, 0, 35))
    rig.send_and_drain(translation_report(35, 0, 0))
    sample = rig.source.latest(rig.now())
    assert sample is not None
    assert_allclose(sample.rotation_deflection, [-1.0, 0.0, -0.1])
    assert_allclose(sample.deflection, [0.1, 0.0, 0.0])


def test_after_an_overrun_the_rotation_is_zero_until_its_own_report() -> None:
    rig = Rig(start_reader=False)
    rig.source.open()
    rig.send_and_drain(rotation_report(175, 0, 0), translation_report(35, 0, 0))
    rig.send_and_drain(*[rotation_report(350, 0, 0)] * (KERNEL_QUEUE_REPORTS + 5))  # a stall: a full queue
    assert rig.source.overruns == 1
    rig.send_and_drain(translation_report(70, 0, 0))  # the translation is trusted again, not the rotation
    sample = rig.source.latest(rig.now())
    assert sample is not None
    assert_allclose(sample.deflection, [0.2, 0.0, 0.0])
    assert_allclose(sample.rotation_deflection, [0.0, 0.0, 0.0])
    rig.send_and_drain(rotation_report(-35, 0, 0))
    sample = rig.source.latest(rig.now())
    assert sample is not None
    assert_allclose(sample.rotation_deflection, [-0.1, 0.0, 0.0])
    rig.source.close()


@pytest.mark.parametrize(("source", "stuck"), [("joystick", "stuck"), ("held", None), ("body", None)])
def test_a_held_twist_not_refreshed_is_stuck_only_where_rotations_drive(
    source: str, stuck: str | None
) -> None:
    config = Config.model_validate({"control": {"orientation": {"source": source}}})
    rig = Rig(start_reader=False, daemon_config=config)
    rig.source.open()
    rig.send_and_drain(rotation_report(0, 0, 200))
    rig.clock.advance(rig.config.stuck_timeout_s + 0.01)
    rig.source.poll_once()
    assert rig.source.health(rig.now()) == stuck
    rig.source.close()


@settings(max_examples=60, deadline=None)
@given(st.tuples(*[st.integers(-32768, 32767)] * 3))
def test_any_int16_translation_maps_to_clipped_raw_over_350(raw: tuple[int, int, int]) -> None:
    rig = Rig(start_reader=False)
    rig.source.open()
    try:
        rig.send_and_drain(translation_report(*raw))
        sample = rig.source.latest(rig.now())
        assert sample is not None
        x, y, z = raw
        assert_allclose(sample.deflection, np.clip([x / 350, -y / 350, -z / 350], -1.0, 1.0))
        assert np.all(np.abs(sample.deflection) <= 1.0)
    finally:
        rig.source.close()


def test_a_burst_is_drained_in_one_poll_and_the_newest_wins(rig: Rig) -> None:
    reports = [translation_report(i, 0, 0) for i in range(1, 41)]  # fewer than the kernel's queue
    assert rig.send_and_drain(*reports) == 40
    assert rig.device.pending == 0
    sample = rig.source.latest(rig.now())
    assert sample is not None
    assert_allclose(sample.deflection, [40 / 350, 0.0, 0.0])
    assert rig.source.received == 1  # one sample per drain, not one per report
    assert rig.source.overruns == 0 and rig.source.dropped == 0


def test_a_report_the_parser_chokes_on_is_dropped_and_counted() -> None:
    rig = Rig(start_reader=False, device=StandInHidDevice(pad_to_buffer=False))
    rig.source.open()
    try:
        # A one-byte "button" report: pyspacemouse indexes byte 1 without a length check.
        assert rig.send_and_drain(b"\x03", translation_report(0, 70, 0)) == 2  # both read
        assert rig.source.dropped == 1
        assert rig.source.last_drop_reason == "unparsable_report"
        sample = rig.source.latest(rig.now())
        assert sample is not None
        assert_allclose(sample.deflection, [0.0, -0.2, 0.0])
        assert rig.source.health(rig.now()) is None
    finally:
        rig.source.close()


# ---------------------------------------------------------------- health: rest, stuck, unplugged


def test_silence_at_rest_is_not_a_fault(rig: Rig) -> None:
    assert rig.source.latest(rig.now()) is None
    assert rig.source.health(rig.now()) is None
    rig.send_and_drain(translation_report(100, 0, 0), translation_report(0, 0, 0), button_report(left=True))
    rig.clock.advance(60.0)
    assert rig.source.health(rig.now()) is None  # zero deflection (a held button) may stay silent


def test_a_non_zero_value_that_is_not_refreshed_is_stuck(rig: Rig) -> None:
    rig.send_and_drain(translation_report(0, 0, 200))
    rig.clock.advance(0.09)
    assert rig.source.health(rig.now()) is None
    rig.clock.advance(0.02)
    assert rig.source.health(rig.now()) == "stuck"
    rig.send_and_drain(translation_report(0, 0, 200))  # the same value, repeated: fresh again
    assert rig.source.health(rig.now()) is None
    rig.clock.advance(0.2)
    rig.send_and_drain(translation_report(0, 0, 0))  # released
    assert rig.source.health(rig.now()) is None


def test_unplug_mid_motion_stops_the_old_deflection(rig: Rig) -> None:
    rig.send_and_drain(translation_report(350, 0, 0))
    assert rig.source.latest(rig.now()) is not None
    rig.device.send(translation_report(340, 0, 0))  # queued but never read: the device goes first
    rig.bus.unplug(rig.device)
    assert rig.source.poll_once() == 0
    assert rig.source.health(rig.now()) == "unplugged"
    assert rig.source.latest(rig.now()) is None
    assert rig.device.closed == 1
    assert rig.source.unplugs == 1


def test_reconnection_is_rate_limited_and_never_revives_the_old_value(rig: Rig) -> None:
    rig.send_and_drain(translation_report(0, -350, 0))
    rig.bus.unplug(rig.device)
    rig.source.poll_once()
    enumerations = rig.bus.enumerations
    for _ in range(50):  # the clock does not move: no new attempt
        rig.source.poll_once()
    assert rig.bus.enumerations == enumerations
    rig.clock.advance(1.0)
    rig.source.poll_once()  # one attempt, nothing plugged
    assert rig.bus.enumerations == enumerations + 1
    assert rig.source.health(rig.now()) == "unplugged"

    replugged = rig.bus.plug(StandInHidDevice(path="hidraw-standin-1"))
    rig.clock.advance(0.5)
    rig.source.poll_once()
    assert rig.source.health(rig.now()) == "unplugged"  # still within the interval
    rig.clock.advance(0.5)
    rig.source.poll_once()
    assert rig.source.health(rig.now()) is None
    assert rig.source.reconnect_attempts == 2
    assert rig.source.latest(rig.now()) is None  # the pre-unplug deflection is gone for good
    rig.clock.advance(0.001)
    assert rig.source.poll_once() == 0  # reconnected but at rest: silent
    replugged.send(translation_report(0, 0, 35))
    rig.source.poll_once()
    sample = rig.source.latest(rig.now())
    assert sample is not None
    assert_allclose(sample.deflection, [0.0, 0.0, -0.1])


# ---------------------------------------------------------------- the reader thread


@pytest.mark.realtime  # the reader thread
def test_thread_reads_reports_end_to_end(threaded: Rig) -> None:
    assert isinstance(threaded.source, JoystickSource)
    threaded.device.send(
        translation_report(175, 0, 0), rotation_report(10, 10, 10), button_report(right=True)
    )
    wait_until(lambda: threaded.source.reports_processed >= 3, "the reader thread", poll_s=0.001)
    sample = threaded.source.latest(threaded.now())
    assert sample is not None
    assert_allclose(sample.deflection, [0.5, 0.0, 0.0])
    assert sample.buttons == (False, True)
    assert sample.receive_time_s == threaded.now()
    assert threaded.source.health(threaded.now()) is None


@pytest.mark.realtime  # the reader thread
def test_thread_keeps_up_with_bursts(threaded: Rig) -> None:
    for burst in range(20):  # 1000 reports in bursts the kernel's queue holds
        threaded.device.send(*[translation_report(0, (50 * burst + i) % 350, 0) for i in range(50)])
        wait_until(lambda: threaded.device.pending == 0, "the reader thread", poll_s=0.001)
    wait_until(lambda: threaded.source.reports_processed >= 1000, "the reader thread", poll_s=0.001)
    assert threaded.device.kernel_dropped == 0 and threaded.source.overruns == 0
    sample = threaded.source.latest(threaded.now())
    assert sample is not None
    assert_allclose(sample.deflection, [0.0, -(999 % 350) / 350, 0.0])


@pytest.mark.realtime  # the reader thread
def test_thread_unplug_mid_motion_then_stuck_is_not_reported(threaded: Rig) -> None:
    threaded.device.send(translation_report(0, 0, -350))
    wait_until(lambda: threaded.source.reports_processed >= 1, "the reader thread", poll_s=0.001)
    threaded.bus.unplug(threaded.device)
    wait_until(lambda: threaded.source.health(threaded.now()) == "unplugged", "the unplug", poll_s=0.001)
    assert threaded.source.latest(threaded.now()) is None
    threaded.clock.advance(0.5)  # long past stuck_timeout_s: still unplugged, not stuck
    assert threaded.source.health(threaded.now()) == "unplugged"
    threaded.bus.plug(StandInHidDevice(path="hidraw-standin-1"))
    threaded.clock.advance(0.5)
    wait_until(lambda: threaded.source.health(threaded.now()) is None, "the reader thread", poll_s=0.001)
    assert threaded.source.latest(threaded.now()) is None


@pytest.mark.realtime  # the reader thread
def test_close_stops_the_thread_and_closes_the_device(threaded: Rig) -> None:
    threaded.source.close()
    threaded.source.close()
    assert threaded.device.closed == 1
    assert threaded.source.health(threaded.now()) == "closed"


# ---------------------------------------------------------------- opening and failing to


def test_device_name_and_index_select_the_device() -> None:
    rig = Rig(start_reader=False, device_name="SpaceMouseCompact", device_index=1)
    other = rig.bus.plug(StandInHidDevice(path="hidraw-standin-1"))
    rig.source.open()
    try:
        assert other.opened == 1 and rig.device.opened == 0
        assert "SpaceMouseCompact" in rig.source.device_description
    finally:
        rig.source.close()


def test_one_node_listed_twice_counts_once() -> None:
    # hidraw enumeration repeats a node once per usage pair.
    rig = Rig(start_reader=False, device_index=1)
    rig.bus.plug(StandInHidDevice(path=rig.device.path))
    with pytest.raises(AdapterInitError, match="1 supported SpaceMouse found, none at index 1"):
        rig.source.open()


def test_no_device_is_an_init_error_with_setup_advice() -> None:
    rig = Rig(start_reader=False)
    rig.bus.unplug(rig.device)
    with pytest.raises(AdapterInitError, match="udev rule") as error:
        rig.source.open()
    assert "spacenavd" in str(error.value)


def test_a_device_that_cannot_be_opened_is_an_init_error() -> None:
    rig = Rig(start_reader=False, device=StandInHidDevice(refuse_open=True))
    with pytest.raises(AdapterInitError, match="cannot open SpaceMouseCompact"):
        rig.source.open()


def test_an_unknown_device_name_is_an_init_error() -> None:
    rig = Rig(start_reader=False, device_name="SpaceBall")
    with pytest.raises(AdapterInitError, match="unknown device_name"):
        rig.source.open()


def test_missing_pyspacemouse_is_unavailable_with_install_advice(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "pyspacemouse", None)  # import now raises ImportError
    source = create(SpaceMouseConfig(), AdapterContext(now_s=SimulatedClock().now))
    with pytest.raises(AdapterUnavailable, match="pip install pyspacemouse"):
        source.open()


def test_real_discovery_needs_libhidapi_and_says_how_to_install_it() -> None:
    source = create(SpaceMouseConfig(), AdapterContext(now_s=SimulatedClock().now))
    if ctypes.util.find_library("hidapi-hidraw") is None:
        with pytest.raises(AdapterUnavailable, match="apt-get install libhidapi-hidraw0"):
            source.open()
        assert source.health(0.0) == "closed"
        return
    # With the library, discovery works: a real device opens, or there is none to find.
    try:
        source.open()
    except AdapterInitError as error:
        assert "udev rule" in str(error)
    finally:
        source.close()


@pytest.mark.realtime  # a child process
@pytest.mark.slow
def test_importing_the_adapter_does_not_import_the_vendor_library() -> None:
    code = (
        "import sys, adapters.spacemouse, adapters.spacemouse.device; "
        "sys.exit(int('pyspacemouse' in sys.modules or 'easyhid' in sys.modules))"
    )
    assert subprocess.run([sys.executable, "-c", code], cwd=REPO, check=False).returncode == 0


# ---------------------------------------------------------------- config and udev rule


def test_config_defaults_and_strictness() -> None:
    config = SpaceMouseConfig()
    assert config.kind == "spacemouse"
    assert config.stuck_timeout_s == 0.1
    assert config.poll_interval_s == 0.001
    with pytest.raises(ValidationError):
        SpaceMouseConfig.model_validate({"kind": "spacemouse", "stuck_timeout": 0.1})
    with pytest.raises(ValidationError):
        SpaceMouseConfig.model_validate({"kind": "simulated"})
    with pytest.raises(ValidationError):
        SpaceMouseConfig.model_validate({"poll_interval_s": 0.05})


def test_udev_rule_grants_the_3dconnexion_vendor() -> None:
    rules = [
        line
        for line in (REPO / "scripts" / "99-spacemouse.rules").read_text().splitlines()
        if line.strip() and not line.startswith("#")
    ]
    assert any('ATTRS{idVendor}=="256f"' in line and 'KERNEL=="hidraw*"' in line for line in rules)
    assert all('MODE="0660"' in line and 'GROUP="plugdev"' in line for line in rules)


# ---------------------------------------------------------------- device models and discovery


def test_buttons_are_indexed_by_hid_usage_on_every_model() -> None:
    models = supported_models(pyspacemouse)
    assert models["SpaceMouseCompact"].button_names == ("left", "right")
    assert models["SpaceMouseWireless"].button_names == ("left", "right")
    assert models["SpaceMouseWirelessReceiver"].product_id == 0xC62F  # beyond pyspacemouse's table
    pro = models["SpaceMouseProWireless"].buttons
    assert [pro[i] for i in (0, 1, 4, 12, 22, 26)] == ["menu", "fit", "view_right", "1", "esc", "rotation"]
    assert 3 not in pro  # usage 4 (left view): the Pro has no such key
    assert models["UniversalReceiver"].buttons == {0: "left/menu", 1: "right/fit"}
    paired = supported_models(pyspacemouse, "SpaceMouseProWireless")["UniversalReceiver"]
    assert paired.buttons == pro
    # Every index reads bit i of report 3's bitmask, whatever order pyspacemouse lists the keys in.
    specs = models["SpaceMouseProWireless"].info.button_specs
    assert [(s.channel, s.byte, s.bit) for s in specs[:2]] == [(3, 1, 0), (3, 1, 1)]
    assert (specs[12].byte, specs[12].bit, specs[26].byte, specs[26].bit) == (2, 4, 4, 2)


def test_the_usb_port_of_a_node() -> None:
    assert usb_port_of("1-2:1.0") == "1-2"  # hidapi's libusb backend names the interface itself
    assert usb_port_of("3-1.4:1.1") == "3-1.4"
    assert usb_port_of("IOService:/AppleACPIPlatformExpert/XHC") is None
    assert usb_port_of("/dev/hidraw-that-does-not-exist") is None


def test_interfaces_group_into_physical_devices_by_serial_and_port() -> None:
    bus = StandInHidBus(universal_receiver("wireless"), compact("A"), universal_receiver(), compact("B"))
    models = {(m.vendor_id, m.product_id): m for m in supported_models(pyspacemouse).values()}
    for port_of in (bus.port_of, lambda path: None):  # with ports, and without (enumeration order alone)
        devices = physical_devices(bus.enumerate(), models, port_of)
        assert [(d.model.name, d.serial, len(d.interfaces)) for d in devices] == [
            ("UniversalReceiver", "", 5),
            ("SpaceMouseCompact", "A", 1),
            ("UniversalReceiver", "", 5),
            ("SpaceMouseCompact", "B", 1),
        ]


def test_new_config_keys_are_strict() -> None:
    config = SpaceMouseConfig.model_validate(
        {"interface": 1, "paired_device": "SpaceMouseWireless", "never_spoke_after_s": 0.0}
    )
    assert (config.interface, config.paired_device, config.never_spoke_after_s) == (
        1,
        "SpaceMouseWireless",
        0,
    )
    assert SpaceMouseConfig().interface is None and SpaceMouseConfig().never_spoke_after_s == 1.0
    for bad in ({"paired_device": "SpaceMouseCompact"}, {"interface": -1}, {"never_spoke_after_s": -1.0}):
        with pytest.raises(ValidationError):
            SpaceMouseConfig.model_validate(bad)
