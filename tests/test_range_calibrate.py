"""``bodylink range-calibrate``: the simulated participant's sweep, the participant's range file, the
config that names it (applied at load, kept in the effective config every recording stores), and
Must show 4 of issue 14: with a small range of motion the whole task sphere is out of reach in body
mode before the range calibration and within reach after it."""

from __future__ import annotations

import asyncio
from pathlib import Path

import numpy as np
import pytest
import yaml

from apps.cli import main
from apps.participant.reach import closest_reach
from apps.participant.thorax import Stance
from daemon.clock import SimulatedClock
from daemon.config import Config, ConfigError, load_config, parse_config
from daemon.control.robot_model import RobotModel
from daemon.runtime import Daemon
from daemon.task.targets import fibonacci_sphere

LIMITS_RAD = (0.12, 0.08, 0.06)
SMALL_RANGE: dict[str, object] = {"posture_limits_rad": list(LIMITS_RAD), "body_step_range_m": 0.02}
SPHERE_POINTS = 2
SHORT_TASK = {
    "sphere_targets": SPHERE_POINTS
}  # 4 targets: two sphere points and the centre after each


def _write(path: Path, document: dict[str, object]) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(document), encoding="utf-8")
    return path


@pytest.fixture(scope="module")
def fitted(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small-range participant's config, its range calibration run, and the config naming the file."""
    folder = tmp_path_factory.mktemp("range")
    common = {"zenoh": {"enabled": False}, "task": SHORT_TASK, "simulated_operator": SMALL_RANGE}
    before = _write(folder / "before.yaml", {**common, "control": {"mode": "body"}})
    out = folder / "participants" / "p07" / "range.yaml"
    status = main(
        [
            "range-calibrate",
            "--participant",
            "p07",
            "--config",
            str(before),
            "--out",
            str(out),
            "--seconds-per-direction",
            "1.5",
        ]
    )
    assert status == 0 and out.exists()
    _write(
        folder / "after.yaml",
        {**common, "control": {"mode": "body", "range_fit": "participants/p07/range.yaml"}},
    )
    return folder


def test_the_sweep_finds_the_participants_own_range_and_its_pivot(fitted: Path) -> None:
    document = yaml.safe_load((fitted / "participants" / "p07" / "range.yaml").read_text())
    extents = document["range"]
    for key, limit in zip(("yaw_rad", "pitch_rad", "roll_rad"), LIMITS_RAD, strict=True):
        low, high = extents[key]
        assert -limit - 0.004 < low < -0.95 * limit and 0.95 * limit < high < limit + 0.004, key
    assert 0.018 < -extents["lean_m"][0] < 0.023 and 0.018 < extents["lean_m"][1] < 0.023
    # The thorax turns about its lower back, 0.35 m below the marker (apps.participant.thorax).
    np.testing.assert_allclose(extents["pivot_in_body_m"], [0.0, 0.0, -0.35], atol=0.02)
    assert document["derived"]["rotation_gain"] > 2.0 and document["derived"]["translation_gain"] > 8.0


def test_the_config_takes_its_gains_from_the_file_and_keeps_the_file_in_the_effective_config(
    fitted: Path,
) -> None:
    config = load_config(fitted / "after.yaml")
    fit = config.control.range_fit
    assert fit is not None and fit.file == "participants/p07/range.yaml" and fit.participant == "p07"
    assert config.control.amplification.rotation_gain == fit.derived.rotation_gain
    assert config.control.bubble.zone_deg == fit.derived.bubble_zone_deg
    recorded = config.model_dump(mode="json")  # what every recording stores as the run's config
    assert parse_config(recorded, "<recording>") == config


def test_an_edited_file_or_gains_typed_beside_it_are_refused_naming_file_and_key(fitted: Path) -> None:
    range_file = fitted / "participants" / "p07" / "range.yaml"
    document = yaml.safe_load(range_file.read_text())
    document["derived"]["rotation_gain"] *= 1.5
    _write(fitted / "edited" / "range.yaml", document)
    base = {"zenoh": {"enabled": False}, "simulated_operator": SMALL_RANGE}
    edited = _write(fitted / "edited.yaml", {**base, "control": {"range_fit": "edited/range.yaml"}})
    with pytest.raises(
        ConfigError, match=r"control.range_fit = 'edited/range.yaml': .*derived.rotation_gain"
    ):
        load_config(edited)
    typed = {"range_fit": "participants/p07/range.yaml", "amplification": {"rotation_gain": 3.0}}
    beside = _write(fitted / "beside.yaml", {**base, "control": typed})
    with pytest.raises(ConfigError, match=r"the file sets control\.amplification"):
        load_config(beside)
    missing = _write(fitted / "missing.yaml", {**base, "control": {"range_fit": "nobody/range.yaml"}})
    with pytest.raises(ConfigError, match=r"control\.range_fit = 'nobody/range\.yaml'"):
        load_config(missing)
    recorded = load_config(fitted / "after.yaml").model_dump(mode="json")
    recorded["control"]["amplification"]["rotation_gain"] = 1.0  # a fit kept beside other gains
    with pytest.raises(ConfigError, match="is not the fit's"):
        parse_config(recorded, "<recording>")


def test_a_participant_id_that_is_not_a_folder_name_is_a_usage_error(tmp_path: Path) -> None:
    assert main(["range-calibrate", "--participant", "../p1", "--out", str(tmp_path / "r.yaml")]) == 2
    assert not (tmp_path / "r.yaml").exists()


def _reached(config: Config, duration_s: float) -> int:
    """Targets validated in a trial of at most ``duration_s`` of daemon time (it waits at a target it
    cannot reach)."""
    with Daemon(config, SimulatedClock()) as daemon:
        asyncio.run(daemon.run(duration_s=duration_s, until_trial_done=True))
        trial = daemon.pipeline.task.trial
        assert trial is not None
        return sum(result.reached for result in trial.results)


@pytest.mark.slow  # two simulated trials: 8 s before (stuck), 4 targets after (about 22 s)
def test_must_show_4_the_small_range_reaches_the_whole_sphere_only_after_its_calibration(
    fitted: Path,
) -> None:
    before, after = load_config(fitted / "before.yaml"), load_config(fitted / "after.yaml")
    # Why before: the nearest the body can put the tip to each sphere point is beyond the tolerance.
    model = RobotModel.from_config(before.robot)
    effector = model.effector_pose(model.start_joint_positions_rad).position
    operator = before.simulated_operator
    stance = Stance.facing(effector + np.array(operator.thorax_offset_from_effector_m), effector)
    gains = after.control.amplification
    tolerance_m = before.task.tolerance_m
    for point in effector + before.task.sphere_radius_m * fibonacci_sphere(SPHERE_POINTS):
        assert closest_reach(operator, stance, effector, point).gap_m > tolerance_m
        fitted_reach = closest_reach(
            operator,
            stance,
            effector,
            point,
            gains.rotation_gain,
            gains.translation_gain,
            gains.pivot_in_body_m,
        )
        assert fitted_reach.gap_m < 0.1 * tolerance_m and not any(fitted_reach.pinned[:3])
    # 8 s: half as long again as a reachable target takes; the first sphere point stays out of reach.
    assert _reached(before, 8.0) == 0
    assert _reached(after, 60.0) == 2 * SPHERE_POINTS
