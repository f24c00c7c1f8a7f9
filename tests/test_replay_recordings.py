"""The regression check: the reference recordings (``tests/recordings/``, made by
``scripts/make_recordings.py`` with the control code of their commit) replay bit for bit.

A change to the control code that keeps its behaviour keeps every joint velocity command of these
runs; a change that means to alter it says so in its commit and remakes them with the script. Bit
for bit on a processor with the recording's instruction set (``bodylink/run``'s ``machine``); to
rounding (1e-9 rad/s) elsewhere, where numpy's vectorised functions may differ in the last bit.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from daemon.record.run_info import machine
from daemon.replay import read_tape, replay

pytestmark = pytest.mark.slow  # the reference recordings replayed

RECORDINGS = sorted((Path(__file__).parent / "recordings").glob("*.mcap"))


def test_the_reference_recordings_are_there() -> None:
    assert [path.stem for path in RECORDINGS] == ["body-gen3", "dual-gen3", "joystick-jaco2"]


@pytest.mark.parametrize("robot", ["recorded", "fake"])
@pytest.mark.parametrize("path", RECORDINGS, ids=[path.stem for path in RECORDINGS])
def test_a_reference_recording_replays_bit_for_bit(path: Path, robot: str) -> None:
    tape = read_tape(path)
    assert tape.recording.complete and sum(any(c) for c in tape.commands_sent.values()) > 300
    result = replay(tape, robot=robot)  # type: ignore[arg-type]
    if tape.run.get("machine") != machine():
        # numpy's vectorised functions may differ in the last bit on another instruction set: there
        # the commands must agree to rounding, and bit for bit only on the recording's own kind.
        assert result.largest_difference_rad_s < 1e-9, (path.name, robot, result.first_difference)
        return
    assert result.identical, (
        f"{path.name} with the {robot} robot: tick {result.first_difference} differs, the largest "
        f"difference is {result.largest_difference_rad_s:.3g} rad/s (an intended change remakes the "
        "recordings with scripts/make_recordings.py)"
    )
    assert result.equal_ticks == result.ticks == len(tape.commands_sent)
