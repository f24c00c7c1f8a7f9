"""``bodylink run`` end to end on the simulated clock, as a user runs it (the installed console script).

A full trial (30 targets, ~170 s of simulated time) costs about two minutes of CPU on these machines
(the tick's cost is issue 10's), so the trials here run 4 targets (the same sphere, fewer points: two
sphere points, each followed by the center; the paper's whole trial in every mode is run by a
simulated study session, 7 trials of 30 targets: see the README's "Study sessions"); the runs start
together in one module-scoped fixture and the tests only read their outputs.
"""

from __future__ import annotations

import json
import re
import socket
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from kit.zenoh_loopback import loopback_endpoint

from apps.cli import EXIT_CONFIG, EXIT_FAILURE, main

# bodylink processes on the simulated clock: no verdict depends on wall-clock time (a 300 s bound per run
# only catches a hang), so they run in the parallel pass, where they keep both cores busy.
pytestmark = pytest.mark.slow

BODYLINK = Path(sys.executable).parent / "bodylink"
TARGETS = 30  # the default trial: 15 sphere points, each followed by a return to the center
RATE_HZ = 200.0
RUN_TIMEOUT_S = 300.0
TARGET_LINE = re.compile(r"^target +(\d+)/(\d+) reached in +(\d+\.\d\d) s {2}\((center|sphere point \d+)\)$")
SUMMARY_TARGET_KEYS = {"index", "position_in_world", "reached", "completion_time_s"}


@dataclass
class Run:
    """One finished ``bodylink run``.

    Attributes:
        returncode: the exit status.
        stdout: what it printed.
        stderr: its diagnostics.
        summary: the ``--summary`` JSON document (None if not written).
    """

    returncode: int
    stdout: str
    stderr: str
    summary: dict[str, Any] | None

    def describe(self) -> str:
        return f"exit {self.returncode}\n--- stdout (tail)\n{self.stdout[-2000:]}\n--- stderr\n{self.stderr}"


# name -> (config document, extra arguments). A trial of 2 targets (one point of the same sphere, then the
# centre) keeps the suite's longest fixture within its budget while every mode and both arms run a trial
# end to end.
SHORT_SPHERE_TARGETS = 1
RUNS: dict[str, tuple[dict[str, Any], list[str]]] = {
    "joystick": (
        {"zenoh": {"listen": ["<free>"]}, "task": {"sphere_targets": SHORT_SPHERE_TARGETS}},
        ["--mode", "joystick"],
    ),
    "body": (
        {"zenoh": {"listen": ["<free>"]}, "task": {"sphere_targets": SHORT_SPHERE_TARGETS}},
        ["--mode", "body"],
    ),
    "dual": (
        {"zenoh": {"listen": ["<free>"]}, "task": {"sphere_targets": SHORT_SPHERE_TARGETS}},
        ["--mode", "dual"],
    ),
    "mixed": (
        {"zenoh": {"enabled": False}, "task": {"sphere_targets": SHORT_SPHERE_TARGETS}},
        ["--mode", "mixed"],
    ),
    "jaco2": (
        {
            "zenoh": {"enabled": False},
            "robot": {"model": "jaco2"},
            "task": {"sphere_targets": SHORT_SPHERE_TARGETS},
        },
        [],
    ),
    "short": ({"zenoh": {"enabled": False}}, ["--mode", "body", "--duration", "12"]),
}


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Run]:
    """Start every run at once, then wait for all of them."""
    folder = tmp_path_factory.mktemp("cli_runs")
    started: dict[str, tuple[subprocess.Popen[str], Path]] = {}
    try:
        for name, (document, extra) in RUNS.items():
            zenoh = document["zenoh"]
            if zenoh.get("listen") == ["<free>"]:
                document = {**document, "zenoh": {**zenoh, "listen": [loopback_endpoint()]}}
            config_path = folder / f"{name}.yaml"
            config_path.write_text(yaml.safe_dump(document), encoding="utf-8")
            summary_path = folder / f"{name}.summary.json"
            command = [str(BODYLINK), "run", "--clock", "sim", "--config", str(config_path)]
            command += ["--summary", str(summary_path), *extra]
            process = subprocess.Popen(
                command, cwd=folder, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
            )
            started[name] = (process, summary_path)
        finished = {}
        for name, (process, summary_path) in started.items():
            stdout, stderr = process.communicate(timeout=RUN_TIMEOUT_S)
            summary = json.loads(summary_path.read_text()) if summary_path.exists() else None
            finished[name] = Run(process.returncode, stdout, stderr, summary)
        return finished
    finally:
        for process, _ in started.values():
            if process.poll() is None:
                process.kill()
                process.wait()


def target_lines(stdout: str) -> list[tuple[int, int, float]]:
    """(1-based index, total, completion time [s]) of every "target ... reached" line."""
    found = []
    for line in stdout.splitlines():
        match = TARGET_LINE.match(line)
        if match:
            found.append((int(match[1]), int(match[2]), float(match[3])))
    return found


def final_table_row(stdout: str) -> list[str]:
    """The cells of the row of the end-of-run table."""
    lines = stdout.splitlines()
    start = lines.index("completion time per target")
    header, row = lines[start + 1].split(), lines[start + 2].split()
    assert header == ["mode", "reached", "median_s", "q1_s", "q3_s", "min_s", "max_s"]
    return row


def check_summary_shape(
    summary: dict[str, Any], mode: str, robot: str, total: int = TARGETS
) -> list[dict[str, Any]]:
    assert summary["mode"] == mode
    assert summary["robot"] == robot
    assert summary["clock"] == "sim"
    targets = summary["targets"]
    assert isinstance(targets, list) and len(targets) == total
    for index, target in enumerate(targets):
        assert set(target) == SUMMARY_TARGET_KEYS
        assert target["index"] == index
        position = target["position_in_world"]
        assert isinstance(position, list) and len(position) == 3
        assert all(isinstance(v, float) for v in position)
        assert isinstance(target["reached"], bool)
        time_s = target["completion_time_s"]
        assert (time_s is None) == (not target["reached"])
        assert time_s is None or isinstance(time_s, float)
    return list(targets)


@pytest.mark.parametrize(
    ("name", "mode", "robot"),
    [
        ("joystick", "joystick", "gen3"),
        ("body", "body", "gen3"),
        ("dual", "dual", "gen3"),
        ("mixed", "mixed", "gen3"),
        ("jaco2", "dual", "jaco2"),
    ],
)
def test_full_trial_reaches_every_target(runs: dict[str, Run], name: str, mode: str, robot: str) -> None:
    run = runs[name]
    task = RUNS[name][0].get("task", {})
    targets_total = 2 * task["sphere_targets"] if "sphere_targets" in task else TARGETS
    assert run.returncode == 0, run.describe()
    assert run.summary is not None
    targets = check_summary_shape(run.summary, mode, robot, targets_total)

    assert all(t["reached"] for t in targets), run.describe()
    times = np.array([t["completion_time_s"] for t in targets])
    assert np.all((times > 1.0) & (times < 30.0)), times
    assert 3.0 < float(np.median(times)) < 12.0

    # The trial's geometry: the targets alternate between the sphere and its center.
    center = np.array(targets[1]["position_in_world"])
    for target in targets:
        position = np.array(target["position_in_world"])
        distance = float(np.linalg.norm(position - center))
        expected = 0.0 if target["index"] % 2 == 1 else 0.15
        assert distance == pytest.approx(expected, abs=1e-9)

    # stdout: one line per reached target, in order, with the summary's times ...
    lines = target_lines(run.stdout)
    assert [index for index, _, _ in lines] == list(range(1, targets_total + 1))
    assert all(total == targets_total for _, total, _ in lines)
    np.testing.assert_allclose([t for _, _, t in lines], times, atol=0.006)
    # ... and the final table.
    row = final_table_row(run.stdout)
    assert row[:2] == [mode, f"{targets_total}/{targets_total}"]
    assert float(row[2]) == pytest.approx(float(np.median(times)), abs=0.006)
    assert float(row[5]) == pytest.approx(times.min(), abs=0.006)
    assert float(row[6]) == pytest.approx(times.max(), abs=0.006)
    assert run.summary["missed_ticks"] == 0, "the simulated clock never misses a tick"
    assert f"ticks {run.summary['ticks']}, missed ticks 0" in run.stdout


def test_duration_ends_a_sim_run_early_and_reports_unreached_targets(runs: dict[str, Run]) -> None:
    run = runs["short"]
    assert run.returncode == 0, run.describe()
    assert run.summary is not None
    targets = check_summary_shape(run.summary, "body", "gen3")

    reached = [t for t in targets if t["reached"]]
    assert 1 <= len(reached) < TARGETS
    # Targets are validated in order: the reached ones come first.
    assert [t["index"] for t in reached] == list(range(len(reached)))
    assert all(t["completion_time_s"] is None for t in targets[len(reached) :])
    # 12 s of run, then the controlled stop that ends every run (at most 0.3 s).
    assert 12.0 * RATE_HZ <= run.summary["ticks"] <= 12.3 * RATE_HZ
    assert run.summary["completion_time_s"]["reached"] == len(reached)
    assert run.summary["completion_time_s"]["total"] == TARGETS

    assert len(target_lines(run.stdout)) == len(reached)
    row = final_table_row(run.stdout)
    assert row[:2] == ["body", f"{len(reached)}/{TARGETS}"]
    assert re.search(r"run time 12\.[0-3] s", run.stdout)


# --- in-process: arguments and start failures (no full trial) ---------------------------------------


def test_a_non_positive_duration_is_an_argument_error(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["run", "--clock", "sim", "--duration", "0"]) == EXIT_CONFIG
    assert "--duration must be > 0" in capsys.readouterr().err


def test_an_unknown_mode_is_an_argument_error(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main(["run", "--mode", "telepathy"])
    assert exit_info.value.code == EXIT_CONFIG
    assert "telepathy" in capsys.readouterr().err


def test_a_taken_zenoh_port_fails_the_start_naming_the_endpoint(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as holder:
        holder.bind(("127.0.0.1", 0))
        holder.listen()
        endpoint = f"tcp/127.0.0.1:{holder.getsockname()[1]}"
        config_path = tmp_path / "taken.yaml"
        config_path.write_text(yaml.safe_dump({"zenoh": {"listen": [endpoint]}}), encoding="utf-8")

        code = main(["run", "--clock", "sim", "--duration", "1", "--config", str(config_path)])

    assert code == EXIT_FAILURE
    captured = capsys.readouterr()
    assert endpoint in captured.err
    assert "completion time per target" not in captured.out


def test_a_failing_input_with_a_working_robot_fails_the_start_cleanly(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The fake arm opens, the body source cannot: the start fails naming the body, and the arm that
    was opened is stopped and closed on the way out (no traceback)."""
    config_path = tmp_path / "no-motive.yaml"
    config_path.write_text(
        yaml.safe_dump(
            {
                "zenoh": {"enabled": False},
                # An address this machine does not have: the NatNet sockets cannot be opened.
                "inputs": {"body": {"kind": "natnet", "local_address": "192.0.2.1", "rigid_body_name": "t"}},
            }
        ),
        encoding="utf-8",
    )
    assert main(["run", "--clock", "sim", "--duration", "1", "--config", str(config_path)]) == EXIT_FAILURE
    err = capsys.readouterr().err
    assert "cannot start" in err and "body (natnet)" in err and "192.0.2.1" in err
    assert "Traceback" not in err and "robot" not in err.split("cannot start", 1)[1]
