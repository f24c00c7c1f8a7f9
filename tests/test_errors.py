"""One root error type: every error the project raises on purpose is a BodylinkError with its evidence."""

from __future__ import annotations

from pathlib import Path

import pytest

from adapters.base import AdapterInitError
from common.errors import BodylinkError
from daemon.config import ConfigError, load_config
from daemon.record import Recorder, RecordingOpenError
from protocol.codec import CodecError
from protocol.state import StateCodecError, decode_state


def test_a_config_error_carries_the_file_and_the_problems(tmp_path: Path) -> None:
    path = tmp_path / "config.yaml"
    path.write_text("loop:\n  rate_hz: 5\n")
    with pytest.raises(BodylinkError) as caught:
        load_config(path)
    error = caught.value
    assert isinstance(error, ConfigError)
    assert error.evidence["source"] == str(path)
    problems = error.evidence["problems"]
    assert isinstance(problems, list) and any("loop.rate_hz" in problem for problem in problems)


def test_an_adapter_error_names_its_adapter() -> None:
    error = AdapterInitError("natnet", "no Motive server answered")
    assert isinstance(error, BodylinkError) and error.evidence == {"adapter": "natnet"}
    assert str(error) == "natnet: no Motive server answered"


def test_a_recording_that_cannot_open_is_an_oserror_and_a_bodylink_error(tmp_path: Path) -> None:
    target = tmp_path / "missing-folder" / "run.mcap"
    with pytest.raises(RecordingOpenError) as caught:
        Recorder(str(target), 1.0, lambda: 0.0)
    error = caught.value
    assert isinstance(error, OSError) and isinstance(error, BodylinkError)
    assert error.evidence["path"] == str(target) and error.errno is not None


def test_an_undecodable_message_is_a_bodylink_error() -> None:
    with pytest.raises(BodylinkError) as caught:
        decode_state(b"{not json")
    assert isinstance(caught.value, (StateCodecError, CodecError))
