"""Failure modes of the SpaceMouse against the real devices (issue 8, items 14-20), over the real adapter.

Every case drives the real :class:`~adapters.spacemouse.device.SpaceMouseSource` (pyspacemouse's own
report parser) through the HID stand-in of tests/kit/spacemouse_fakes.py: each model's interfaces and
report layout (the Universal Receiver's five interfaces, only one of which speaks), several devices
on one bus, the kernel's 63-report queue. Time is a simulated clock. Where the case is about the arm,
the real loop runs (:class:`LoopRun`) with the adapter as its joystick, read once per tick.

14. ``test_fm14_*``: the receiver speaks on another interface; a device that never spoke.
15. ``test_fm15_*``: buttons by HID usage on every device; a safety button the device lacks.
16. ``test_fm16_*``: the original Wireless receiver (256f:c62f).
17. ``test_fm17_*``: the lab's axis mapping and ``bodylink check-joystick``.
18. ``test_fm18_*``: a replug with two devices.
19. ``test_fm19_*``: a leftover value inside the deadband is rest, not stuck.
20. ``test_fm20_*``: a full kernel queue after a reader stall; the radio-gap budget.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

pytest.importorskip("pyspacemouse", reason="the spacemouse extra is not installed (pip install pyspacemouse)")

from kit.failure_helpers import LoopRun, loopback_config, setter, speed
from kit.spacemouse_fakes import (
    KERNEL_QUEUE_REPORTS,
    WIRELESS_RECEIVER_PRODUCT_ID,
    StandInHidBus,
    StandInSpaceMouse,
    button_report,
    compact,
    motion_report,
    pro_wireless,
    universal_receiver,
    wireless,
)
from test_failure_modes_inputs import TICK_S, arm_replies, assert_moving, stop_window

from adapters import registry
from adapters.base import AdapterInitError
from adapters.joystick_mapping import JoystickMappingConfig, at_rest
from adapters.registry import AdapterContext
from adapters.spacemouse.config import SpaceMouseConfig
from adapters.spacemouse.device import HIDRAW_QUEUE_REPORTS, SpaceMouseSource
from adapters.spacemouse.report_gaps import (
    gap_room_s,
    gap_statistics,
    held_gap_statistics,
    lost_reports_tolerated,
)
from apps.cli import main
from apps.commands.joystick_check import check_joystick, participant_from_config, verdict
from daemon.clock import SimulatedClock
from daemon.config import Config, load_config
from daemon.config.safety import AgeLimits, SafetyConfig
from daemon.sense.joystick_guard import JoystickSampleGuard

pytestmark = pytest.mark.slow  # simulated loop runs

REPO = Path(__file__).resolve().parents[1]
LAB_CONFIG = REPO / "config.lab.yaml"
FULL = 350  # raw HID counts of a full deflection


class Reader:
    """The real adapter on a stand-in bus, stepped by hand on a simulated clock."""

    def __init__(
        self, *mice: StandInSpaceMouse, daemon_config: Config | None = None, **adapter: object
    ) -> None:
        self.clock = SimulatedClock(start_s=100.0)
        self.mice = list(mice)
        self.bus = StandInHidBus(*mice)
        self.source = SpaceMouseSource(
            SpaceMouseConfig.model_validate(adapter),
            AdapterContext(now_s=self.clock.now, config=daemon_config),
            enumerate_hid=self.bus.enumerate,
            port_of=self.bus.port_of,
            start_reader=False,
        )

    def now(self) -> float:
        return self.clock.now()

    def step(self, dt_s: float = 0.001) -> int:
        self.clock.advance(dt_s)
        return self.source.poll_once()

    def sample(self) -> Any:
        sample = self.source.latest(self.now())
        assert sample is not None, "no sample"
        return sample


@pytest.fixture
def reader_of() -> Iterator[Any]:
    readers: list[Reader] = []

    def make(*mice: StandInSpaceMouse, **settings: Any) -> Reader:
        reader = Reader(*mice, **settings)
        readers.append(reader)
        return reader

    yield make
    for reader in readers:
        reader.source.close()


class MouseRig:
    """The real adapter as the loop's joystick (read once per tick), on one stand-in device.

    :meth:`start` builds the loop with this adapter in its joystick slot (by injection).
    """

    def __init__(self, mouse: StandInSpaceMouse, **adapter: object) -> None:
        self.mouse = mouse
        self.bus = StandInHidBus(mouse)
        self._adapter = SpaceMouseConfig.model_validate(adapter)
        self.source: SpaceMouseSource | None = None
        self.push: tuple[int, int, int] | None = None  # raw HID translation, repeated every tick
        self.reading = True  # False: the reader thread is stalled

    def _create(self, slot: str, slot_config: Any, context: AdapterContext) -> Any:
        if slot != "joystick":
            return registry.create(slot, slot_config, context)
        self.source = SpaceMouseSource(
            self._adapter,
            context,
            enumerate_hid=self.bus.enumerate,
            port_of=self.bus.port_of,
            start_reader=False,
        )
        return self.source

    def start(self, config: Config) -> LoopRun:
        """The loop, its joystick this adapter (the daemon opens and closes it)."""
        run = LoopRun.start(config, create_adapter=self._create)
        run.every_tick.append(self.feed)
        return run

    def feed(self, now_s: float) -> None:
        if self.push is not None:
            self.mouse.push(*self.push)
        if self.reading:
            assert self.source is not None
            self.source.poll_once()


# == 14. The Universal Receiver speaks on one of five interfaces ==========================================


@pytest.mark.parametrize(("paired", "speaking"), [("wireless", 1), ("pro_wireless", 0)])
def test_fm14_receiver_every_interface_is_opened_and_the_one_that_reports_is_kept(
    reader_of: Any, paired: str, speaking: int
) -> None:
    receiver = universal_receiver(paired)
    reader = reader_of(receiver)
    reader.source.open()
    assert [i.opened for i in receiver.interfaces] == [1, 1, 1, 1, 1], "every interface, once"
    assert reader.source.device_identity.interface is None  # nobody has spoken yet
    reader.step()
    assert reader.source.latest(reader.now()) is None and reader.source.health(reader.now()) is None

    receiver.push(0, -FULL, 0)  # away from the user
    reader.step()
    assert_allclose(reader.sample().deflection, [0.0, 1.0, 0.0])
    assert reader.source.device_identity.interface == speaking
    closed = [i.closed for i in receiver.interfaces]
    assert closed == [0 if n == speaking else 1 for n in range(5)], "the silent ones are closed"
    assert f"reading interface {speaking}" in reader.source.device_description


def test_fm14_a_configured_interface_is_the_only_one_opened(reader_of: Any) -> None:
    receiver = universal_receiver("wireless")
    reader = reader_of(receiver, interface=1)
    reader.source.open()
    assert [i.opened for i in receiver.interfaces] == [0, 1, 0, 0, 0]
    receiver.push(FULL, 0, 0)
    reader.step()
    assert_allclose(reader.sample().deflection, [1.0, 0.0, 0.0])
    with pytest.raises(AdapterInitError, match=r"has no interface 7 \(it has 0, 1, 2, 3, 4\)"):
        reader_of(universal_receiver("wireless"), interface=7).source.open()


def test_fm14_a_device_that_never_spoke_says_so_and_one_touch_clears_it(reader_of: Any) -> None:
    receiver = universal_receiver(None)  # the Wireless is switched off: no interface says anything
    reader = reader_of(receiver, never_spoke_after_s=1.0)
    reader.source.open()
    for _ in range(900):
        reader.step()
    assert reader.source.health(reader.now()) is None, "silence right after opening: a device at rest"
    for _ in range(200):
        reader.step()
    assert reader.source.health(reader.now()) == "never_spoke"
    receiver.speaking = receiver.interfaces[1]  # switched on; the operator presses and releases a button
    receiver.press(0)
    reader.step()
    assert reader.source.health(reader.now()) is None
    assert reader.sample().buttons == (True, False)
    receiver.press()
    reader.clock.advance(60.0)
    reader.step()
    assert reader.source.health(reader.now()) is None, "once it has spoken, silence is rest again"


def test_fm14_arming_needs_a_device_that_has_spoken() -> None:
    config = loopback_config("joystick", task={"enabled": False})
    receiver = universal_receiver(None)
    mouse = MouseRig(receiver, never_spoke_after_s=1.0)
    with mouse.start(config) as run:
        run.arm_at(1.2)  # silent since the start: refused
        run.at(1.3, setter(receiver, "speaking", receiver.interfaces[1]))
        run.at(1.3, setter(mouse, "push", (0, 0, 0)))  # touched: zero reports on interface 1
        run.at(1.35, setter(mouse, "push", None))
        run.arm_at(1.4)
        run.at(1.45, setter(mouse, "push", (200, 0, 0)))
        run.run(1.8)
    assert arm_replies(run) == [(1.2, False, "joystick_never_spoke"), (1.4, True, None)]
    assert run.first(lambda s: True, from_s=1.2).sources.joystick.health == "never_spoke"
    assert_moving(run, 1.75)  # the Wireless on interface 1 drives the arm


# == 15. Buttons by HID usage =============================================================================


@pytest.mark.parametrize(
    ("make", "settings", "names"),
    [
        (compact, {}, ("left", "right")),
        (wireless, {}, ("left", "right")),
        (lambda: wireless(product_id=WIRELESS_RECEIVER_PRODUCT_ID), {}, ("left", "right")),
        (lambda: universal_receiver("wireless"), {}, ("left/menu", "right/fit")),
        (lambda: universal_receiver("wireless"), {"paired_device": "SpaceMouseWireless"}, ("left", "right")),
        (
            lambda: universal_receiver("pro_wireless"),
            {"paired_device": "SpaceMouseProWireless"},
            ("menu", "fit"),
        ),
        (pro_wireless, {}, ("menu", "fit")),
    ],
)
def test_fm15_index_1_is_the_same_key_on_every_device(
    reader_of: Any, make: Any, settings: dict[str, Any], names: tuple[str, str]
) -> None:
    mouse = make()
    reader = reader_of(mouse, **settings)
    reader.source.open()
    assert reader.source.button_names[:2] == names
    mouse.press(1)  # the right button, which is the Pro's "fit" (HID button usage 2)
    reader.step()
    buttons = reader.sample().buttons
    assert buttons[1] and not any(buttons[:1] + buttons[2:])
    mouse.press(0)
    reader.step()
    buttons = reader.sample().buttons
    assert buttons[0] and not any(buttons[1:])


def test_fm15_the_pro_keys_are_their_hid_usages(reader_of: Any) -> None:
    mouse = pro_wireless()
    reader = reader_of(mouse)
    reader.source.open()
    names = reader.source.button_names
    for index, name in [(0, "menu"), (1, "fit"), (12, "1"), (15, "4"), (22, "esc"), (26, "rotation")]:
        assert names[index] == name
        mouse.press(index)
        reader.step()
        pressed = [i for i, down in enumerate(reader.sample().buttons) if down]
        assert pressed == [index], name
    mouse.send(bytes.fromhex("03 00 10 00 00 00 00"))  # a capture of key 1 through the receiver
    reader.step()
    assert [i for i, down in enumerate(reader.sample().buttons) if down] == [12]


def test_fm15_the_lab_stop_button_stops_a_wireless_through_the_receiver() -> None:
    config = loopback_config("joystick", task={"enabled": False}, safety={"buttons": {"arm": 0, "stop": 1}})
    receiver = universal_receiver("wireless")
    mouse = MouseRig(receiver)
    with mouse.start(config) as run:
        run.at(0.2, lambda: receiver.press(0))  # left: arm
        run.at(0.25, lambda: receiver.press())
        run.at(0.3, setter(mouse, "push", (150, 0, 0)))
        run.at(0.8, lambda: receiver.press(1))  # right: stop (index 1, as config.lab.yaml says)
        run.run(1.2)
    armed = run.first(lambda s: s.status == "armed")
    assert 0.2 <= armed.t <= 0.2 + 2 * TICK_S
    assert_moving(run, 0.75)
    began, ended = stop_window(run, 0.8)
    assert began.t <= 0.8 + 2 * TICK_S and began.stop_reason == "operator_stop:button"
    assert ended.status == "disarmed" and speed(run.states[-1]) == 0.0


@pytest.mark.parametrize(
    ("make", "settings", "buttons", "refused"),
    [
        (compact, {}, {"arm": 0, "stop": 5}, "stop = 5"),
        (universal_receiver, {}, {"stop": 12}, "stop = 12"),
        (pro_wireless, {}, {"stop": 3}, "stop = 3"),  # the Pro has no key with usage 4
        (universal_receiver, {"paired_device": "SpaceMouseProWireless"}, {"stop": 22}, None),
        (compact, {}, {"arm": 0, "stop": 1}, None),
    ],
)
def test_fm15_a_safety_button_the_device_lacks_refuses_to_start(
    reader_of: Any, make: Any, settings: dict[str, Any], buttons: dict[str, int], refused: str | None
) -> None:
    daemon_config = loopback_config("joystick", safety={"buttons": buttons})
    reader = reader_of(make(), daemon_config=daemon_config, **settings)
    if refused is None:
        reader.source.open()
        return
    with pytest.raises(AdapterInitError) as error:
        reader.source.open()
    message = str(error.value)
    assert refused in message and "has no such button" in message
    assert "(its buttons by index: 0 " in message  # what the device does have, by index and name


# == 16. The original Wireless receiver ===================================================================


def test_fm16_the_original_wireless_receiver_is_read_like_the_cabled_wireless(reader_of: Any) -> None:
    mouse = wireless(product_id=WIRELESS_RECEIVER_PRODUCT_ID)
    reader = reader_of(mouse)
    reader.source.open()
    assert "SpaceMouseWirelessReceiver (256f:c62f" in reader.source.device_description
    mouse.send(motion_report(FULL, 175, -FULL, 10, 20, 30))
    reader.step()
    assert_allclose(reader.sample().deflection, [1.0, -0.5, 1.0])  # HID_Z_UP: y away, z up
    mouse.press(1)
    reader.step()
    assert reader.sample().buttons == (False, True)


# == 17. The lab's axis mapping and the check before the first arm ========================================


class Hand:
    """A participant's hand on the stand-in device, doing what ``check-joystick`` asks."""

    PUSHES: ClassVar[dict[str, tuple[int, int, int]]] = {
        "right": (FULL, 0, 0),
        "away": (0, -FULL, 0),
        "up": (0, 0, -FULL),
    }  # raw HID axes

    def __init__(self, reader: Reader, turned: bool = False) -> None:
        self.reader = reader
        self.turned = turned  # the device sits turned by 90 degrees: "right" comes out as device y
        self.push: tuple[int, int, int] | None = None
        self.said: list[str] = []

    def say(self, line: str) -> None:
        self.said.append(line)
        for word, push in self.PUSHES.items():
            if line.startswith(f"push the cap {word}"):
                self.push = (0, -push[0], push[2]) if self.turned and word == "right" else push
        if line == "let go":
            self.push = (0, 0, 0)

    def sleep(self, dt_s: float) -> None:
        mouse = self.reader.mice[0]
        if self.push is not None:
            mouse.push(*self.push)
            if self.push == (0, 0, 0):
                self.push = None  # a few zero reports on release, then silence
        self.reader.step(dt_s)


def _check(reader_of: Any, axes: tuple[str, str, str], turned: bool = False) -> tuple[Hand, int]:
    config = load_config(LAB_CONFIG)
    mapping = JoystickMappingConfig(
        gain_m_s=0.2, deadband=config.inputs.joystick_mapping.deadband, axes_in_world=axes
    )
    reader = reader_of(wireless())
    reader.source.open()
    hand = Hand(reader, turned)
    participant = participant_from_config(config)
    pushes = check_joystick(
        reader.source, mapping, participant, now_s=reader.now, sleep=hand.sleep, say=hand.say, timeout_s=2.0
    )
    assert pushes is not None, hand.said
    return hand, verdict(pushes, participant, hand.say)


def test_fm17_the_lab_config_states_its_mapping_and_it_points_the_participant_s_way() -> None:
    raw = yaml.safe_load(LAB_CONFIG.read_text(encoding="utf-8"))
    assert "axes_in_world" in raw["inputs"]["joystick_mapping"], "no silent default in the lab config"
    config = load_config(LAB_CONFIG)
    participant = participant_from_config(config)
    assert participant is not None
    assert participant.world_axis("away") == "-x" and participant.world_axis("right") == "+y"
    assert config.inputs.joystick_mapping.axes_in_world == ("+y", "-x", "+z")


def test_fm17_check_joystick_names_where_each_push_moves_the_point(reader_of: Any) -> None:
    hand, status = _check(reader_of, ("+y", "-x", "+z"))
    lines = [line for line in hand.said if "->" in line]
    assert lines == [
        "push right -> +y (the participant's right)   [device +x]",
        "push away from you -> -x (away from the participant, toward the arm)   [device +y]",
        "push up -> +z (up)   [device +z]",
    ]
    assert status == 0 and hand.said[-1] == "the mapping matches the participant's own directions"


def test_fm17_check_joystick_catches_the_identity_mapping_toward_the_trunk(
    reader_of: Any,
) -> None:
    hand, status = _check(reader_of, ("+x", "+y", "+z"))
    assert "push right -> +x (toward the participant)   [device +x]" in hand.said
    assert "WRONG: push right moves the point toward the participant" in hand.said
    assert status == 1
    assert hand.said[-1].endswith('inputs.joystick_mapping.axes_in_world: ["+y", "-x", "+z"]')


def test_fm17_check_joystick_notices_a_turned_device(reader_of: Any) -> None:
    hand, status = _check(reader_of, ("+y", "-x", "+z"), turned=True)
    assert status == 1
    assert any("push right was read as device +y, not +x" in line for line in hand.said)


def test_fm17_check_joystick_refuses_to_start_with_nothing_to_judge_against(
    capsys: pytest.CaptureFixture[str],
) -> None:
    # The default (loopback) config has no keep-out box: without --participant-at a verdict would be
    # a check that cannot fail, so the command refuses, as for a missing argument.
    assert main(["check-joystick", "--timeout", "0.2"]) == 2
    assert "needs where the participant sits: --participant-at X Y Z" in capsys.readouterr().out


def test_fm17_a_push_inside_the_deadband_is_not_taken_for_a_direction(reader_of: Any) -> None:
    # A deadband wider than the usual push threshold: a push must leave it well behind to count.
    mapping = JoystickMappingConfig(gain_m_s=0.2, deadband=0.45, axes_in_world=("+y", "-x", "+z"))
    reader = reader_of(wireless())
    reader.source.open()
    hand = Hand(reader)
    hand.PUSHES = {word: tuple(int(v * 0.4) for v in push) for word, push in Hand.PUSHES.items()}
    participant = participant_from_config(load_config(LAB_CONFIG))
    pushes = check_joystick(
        reader.source, mapping, participant, now_s=reader.now, sleep=hand.sleep, say=hand.say, timeout_s=1.0
    )
    assert pushes is None and any(line.startswith("no push seen within") for line in hand.said)


def test_fm17_the_cli_command_opens_the_configured_joystick(capsys: pytest.CaptureFixture[str]) -> None:
    # No HID library (or no device) on a test machine: the command names the joystick and the reason.
    assert main(["check-joystick", "--config", str(LAB_CONFIG), "--timeout", "0.2"]) == 1
    out = capsys.readouterr().out
    assert "cannot open the joystick (spacemouse): spacemouse:" in out


# == 18. A replug with two devices ========================================================================


def test_fm18_a_replug_reopens_the_same_device_never_the_other(reader_of: Any) -> None:
    first, second = compact("SERIAL-A"), compact("SERIAL-B")
    reader = reader_of(first, second)  # device_index 0: SERIAL-A
    reader.source.open()
    assert reader.source.device_identity.serial == "SERIAL-A"
    reader.bus.unplug(first)
    reader.step()
    assert reader.source.health(reader.now()) == "unplugged"
    for _ in range(3):
        reader.step(1.01)  # reconnection attempts: SERIAL-B is now device 0 of the bus
    assert reader.source.reconnect_attempts == 3 and second.interfaces[0].opened == 0
    assert reader.source.health(reader.now()) == "unplugged"
    back = compact("SERIAL-A")  # replugged, into another port: a new node
    reader.bus.plug(back, port="2-4")
    reader.step(1.01)
    assert reader.source.health(reader.now()) is None and back.interfaces[0].opened == 1
    assert second.interfaces[0].opened == 0
    back.push(0, 0, -FULL)
    reader.step()
    assert_allclose(reader.sample().deflection, [0.0, 0.0, 1.0])


def test_fm18_receivers_without_serial_are_told_apart_by_their_port(reader_of: Any) -> None:
    first, second = universal_receiver("wireless"), universal_receiver("wireless")
    reader = reader_of(first, second, device_index=1)  # plugged into ports 1-1 and 1-2
    reader.source.open()
    second.push(FULL, 0, 0)
    reader.step()
    assert reader.source.device_identity.interface == 1 and reader.source.device_identity.port == "1-2"
    reader.bus.unplug(second)
    reader.step()
    reader.step(1.01)
    assert [i.opened for i in first.interfaces] == [0, 0, 0, 0, 0], "the other receiver is left alone"
    elsewhere = reader.bus.plug(universal_receiver("wireless"), port="3-1")
    reader.step(1.01)
    assert reader.source.health(reader.now()) == "unplugged", "another port: not the same receiver"
    assert isinstance(elsewhere, StandInSpaceMouse) and elsewhere.interfaces[1].opened == 0
    back = universal_receiver("wireless")
    reader.bus.plug(back, port="1-2")
    reader.step(1.01)
    assert reader.source.health(reader.now()) is None
    assert [i.opened for i in back.interfaces] == [0, 1, 0, 0, 0], "only the interface that spoke"


# == 19. A leftover value inside the deadband is rest =====================================================


def test_fm19_a_leftover_inside_the_deadband_then_silence_is_rest_not_stuck() -> None:
    config = loopback_config("joystick", task={"enabled": False})
    deadband = config.inputs.joystick_mapping.deadband
    leftover = int(0.9 * deadband * FULL)  # a spring that does not quite centre
    mouse = MouseRig(compact())
    with mouse.start(config) as run:
        run.at(0.05, setter(mouse, "push", (0, 0, 0)))
        run.arm_at(0.1)
        run.at(0.15, setter(mouse, "push", (200, 0, 0)))
        run.at(0.6, setter(mouse, "push", (leftover, 0, 0)))  # released, the last report is not zero
        run.at(0.65, setter(mouse, "push", None))  # ... and the device goes silent
        run.run(1.8)
    assert all(s.status == "armed" for s in run.between(0.12, 1.79)), "no stop at rest (1.8: the run ends)"
    assert all(s.sources.joystick.health is None for s in run.between(0.65, 1.8))
    held = [s.desired_position_in_world for s in run.between(0.7, 1.8)]
    assert all(position == held[0] for position in held), "the leftover moves the desired point not at all"


@settings(max_examples=80, deadline=None)
@given(
    raw=st.tuples(*[st.integers(-FULL, FULL)] * 3),
    deadband=st.sampled_from([0.0, 0.02, 0.08, 0.2]),
)
def test_fm19_the_adapter_and_the_guard_agree_on_rest(raw: tuple[int, int, int], deadband: float) -> None:
    daemon_config = loopback_config("joystick", inputs={"joystick_mapping": {"deadband": deadband}})
    reader = Reader(compact(), daemon_config=daemon_config)
    reader.source.open()
    try:
        reader.mice[0].push(*raw)
        reader.step()
        sample = reader.sample()
        guard = JoystickSampleGuard(SafetyConfig(), AgeLimits(), deadband)
        verdict_now = guard.update(sample, reader.source.health(reader.now()), reader.now())
        reader.clock.advance(0.5)  # silence, long past stuck_timeout_s
        stuck = reader.source.health(reader.now()) == "stuck"
        assert stuck == (not verdict_now.raw_at_rest) == (not at_rest(sample.deflection, deadband))
    finally:
        reader.source.close()


# == 20. A full kernel queue after a reader stall; radio gaps =============================================


def test_fm20_a_full_queue_is_not_published_as_fresh(reader_of: Any) -> None:
    mouse = wireless()
    reader = reader_of(mouse)
    reader.source.open()
    mouse.send(motion_report(FULL, 0, 0))
    reader.step()
    before = reader.sample()
    # The reader stalls for 1.6 s: the hand pushes (100 reports, a button pressed), then lets go.
    reader.clock.advance(1.6)
    mouse.send(*[motion_report(FULL, 0, 0)] * 40, button_report(left=True), *[motion_report(FULL, 0, 0)] * 59)
    mouse.send(motion_report(0, 0, 0), motion_report(0, 0, 0))  # the release: dropped, the queue is full
    assert mouse.interfaces[0].kernel_dropped == 39
    assert reader.step() == KERNEL_QUEUE_REPORTS == HIDRAW_QUEUE_REPORTS
    assert reader.source.latest(reader.now()) is before, "the backlog is not stamped as new"
    assert reader.source.overruns == 1 and reader.source.last_drop_reason == "hidraw_queue_full"
    assert reader.source.health(reader.now()) == "overrun"
    # A button report after the queue was emptied goes out at once, with the old value and stamp.
    mouse.press(1)
    reader.step()
    pressed = reader.sample()
    assert pressed.buttons == (False, True), "the backlog's press is not replayed; the new one is"
    assert pressed.receive_time_s == before.receive_time_s
    assert_allclose(pressed.deflection, before.deflection)
    mouse.send(motion_report(0, 0, 0))  # the device reports again
    reader.step()
    fresh = reader.sample()
    assert fresh.receive_time_s == reader.now() and not np.any(fresh.deflection)
    assert fresh.buttons == (False, True) and reader.source.health(reader.now()) is None


def test_fm20_a_reader_stall_while_armed_stops_and_the_backlog_does_not_move_the_arm() -> None:
    config = loopback_config("joystick", task={"enabled": False})
    mouse = MouseRig(wireless())
    with mouse.start(config) as run:
        run.at(0.05, setter(mouse, "push", (0, 0, 0)))
        run.arm_at(0.1)
        run.at(0.15, setter(mouse, "push", (200, 0, 0)))
        run.at(0.5, setter(mouse, "reading", False))  # the reader stalls, the hand keeps pushing ...
        run.at(0.9, setter(mouse, "push", (0, 0, 0)))  # ... then lets go: the queue is full, dropped
        run.at(0.95, setter(mouse, "push", None))
        run.at(1.0, setter(mouse, "reading", True))
        run.arm_at(1.2)
        run.run(1.4)
    began = run.first(lambda s: s.status != "armed", from_s=0.5)
    assert began.stop_reason == "joystick_stale"
    assert 0.5 + 0.05 - 1e-6 <= began.t <= 0.5 + 0.05 + 2 * TICK_S
    assert all(s.status != "armed" for s in run.between(began.t, 1.2)), "the backlog re-arms nothing"
    # The reader drains after the tick at 1.005 (in lockstep, a tick after it resumes): the value is
    # unknown from then on, not the backlog's.
    assert all(s.sources.joystick.health == "overrun" for s in run.between(1.0 + 2 * TICK_S, 1.4))
    assert arm_replies(run)[-1] == (1.2, False, "joystick_overrun")
    assert mouse.source.overruns == 1


def test_fm20_radio_gap_budget_of_the_50_ms_decelerate_limit() -> None:
    limits = AgeLimits()  # decelerate_s 0.05, the default and the lab's
    poll_s = SpaceMouseConfig().poll_interval_s
    assert limits.decelerate_s == 0.05 and poll_s == 0.001
    assert lost_reports_tolerated(0.016, limits.decelerate_s, poll_s) == 2  # a Wireless
    assert lost_reports_tolerated(0.008, limits.decelerate_s, poll_s) == 5  # a Compact
    assert gap_room_s(1, 0.016, limits.decelerate_s, poll_s) == pytest.approx(0.017)
    assert gap_room_s(2, 0.016, limits.decelerate_s, poll_s) == pytest.approx(0.001)
    assert gap_room_s(3, 0.016, limits.decelerate_s, poll_s) < 0.0
    stats = gap_statistics([0.0, 0.016, 0.032, 0.080, 0.096], limits.decelerate_s, poll_s)
    assert stats.max_s == pytest.approx(0.048) and stats.over_limit == 0
    stats = gap_statistics([0.0, 0.016, 0.080], limits.decelerate_s, poll_s)
    assert stats.over_limit == 1 and stats.median_s == pytest.approx(0.016)
    # A release between two holds is silence at rest, no radio gap: counted within each hold only.
    held = held_gap_statistics([[0.0, 0.016, 0.032], [2.0, 2.016]], limits.decelerate_s, poll_s)
    assert (held.count, held.over_limit) == (3, 0) and held.max_s == pytest.approx(0.016)


@pytest.mark.parametrize("lost", [0, 1, 2, 3])
def test_fm20_a_held_wireless_losing_reports_against_the_guard(lost: int) -> None:
    """The real adapter and the real guard, stepped every 1 ms, a Wireless reporting every 16 ms."""
    limits = AgeLimits()
    reader = Reader(wireless())
    reader.source.open()
    guard = JoystickSampleGuard(SafetyConfig(), limits, JoystickMappingConfig().deadband)
    try:
        states = []
        for ms in range(400):
            report = ms % 16 == 0
            if report and not (160 <= ms < 160 + 16 * lost):  # reports 10 .. 10 + lost - 1 are lost
                reader.mice[0].push(FULL // 2, 0, 0)
            reader.step()  # poll_interval_s later
            if ms % 5 == 0:  # the loop's 200 Hz ticks
                states.append(guard.update(reader.source.latest(reader.now()), None, reader.now()).state)
        stopped = "decelerate" in states
        assert stopped == (lost > lost_reports_tolerated(0.016, limits.decelerate_s, 0.001)), states
    finally:
        reader.source.close()
