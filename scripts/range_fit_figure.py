"""Issue 14, Must show 4: a small-range participant in body mode before and after its range calibration.

    python scripts/range_fit_figure.py [--sphere-targets 15] [--before-s 60]
                                       [--out docs/range_fit_small_range.png]

A simulated participant with 0.12, 0.08, 0.06 rad of trunk yaw, pitch and roll and 2 cm of lean
(``simulated_operator``) runs the paper's task (``--sphere-targets`` sphere points, each followed by
the centre) in body mode: first with the paper's link (no amplification; the run stops after
``--before-s`` of daemon time, as the trial waits at a target it cannot reach), then after
``bodylink range-calibrate`` with ``control.range_fit`` naming its file. For every sphere point the
figure also gives the nearest the body can put the tip (``apps.participant.reach``), before and
after: the why of a target that is not reached. Prints the numbers; writes the figure.
"""

from __future__ import annotations

import argparse
import asyncio
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import yaml

from apps.cli import main as bodylink
from apps.participant.reach import closest_reach
from apps.participant.thorax import Stance
from daemon.clock import SimulatedClock
from daemon.config import Config, load_config
from daemon.control.robot_model import RobotModel
from daemon.runtime import Daemon
from daemon.task.targets import fibonacci_sphere
from daemon.task.trial import TargetResult

SMALL_RANGE = {"posture_limits_rad": [0.12, 0.08, 0.06], "body_step_range_m": 0.02}


def _trial(config: Config, duration_s: float) -> list[TargetResult]:
    with Daemon(config, SimulatedClock()) as daemon:
        asyncio.run(daemon.run(duration_s=duration_s, until_trial_done=True))
        trial = daemon.pipeline.task.trial
        assert trial is not None
        return list(trial.results)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--sphere-targets", type=int, default=15, help="sphere points (the paper: 15, 30 targets)"
    )
    parser.add_argument(
        "--before-s", type=float, default=60.0, help="daemon time given to the run before [s]"
    )
    parser.add_argument("--out", default="docs/range_fit_small_range.png")
    args = parser.parse_args()
    folder = Path(tempfile.mkdtemp(prefix="range_fit_"))
    common = {
        "zenoh": {"enabled": False},
        "task": {"sphere_targets": args.sphere_targets},
        "simulated_operator": SMALL_RANGE,
    }
    (folder / "before.yaml").write_text(yaml.safe_dump({**common, "control": {"mode": "body"}}))
    fitted = {"mode": "body", "range_fit": "participants/p01/range.yaml"}
    (folder / "after.yaml").write_text(yaml.safe_dump({**common, "control": fitted}))
    out = folder / "participants" / "p01" / "range.yaml"
    assert (
        bodylink(
            [
                "range-calibrate",
                "--participant",
                "p01",
                "--config",
                str(folder / "before.yaml"),
                "--out",
                str(out),
            ]
        )
        == 0
    )
    before, after = load_config(folder / "before.yaml"), load_config(folder / "after.yaml")
    model = RobotModel.from_config(before.robot)
    effector = model.effector_pose(model.start_joint_positions_rad).position
    operator = before.simulated_operator
    stance = Stance.facing(effector + np.array(operator.thorax_offset_from_effector_m), effector)
    gains = after.control.amplification
    points = effector + before.task.sphere_radius_m * fibonacci_sphere(args.sphere_targets)
    gaps_before = [closest_reach(operator, stance, effector, point).gap_m for point in points]
    gaps_after = [
        closest_reach(
            operator,
            stance,
            effector,
            point,
            gains.rotation_gain,
            gains.translation_gain,
            gains.pivot_in_body_m,
        ).gap_m
        for point in points
    ]
    results_before = _trial(before, args.before_s)
    results_after = _trial(after, 30.0 * args.sphere_targets)
    total = 2 * args.sphere_targets
    tolerance_m = before.task.tolerance_m
    times_after = [r.completion_time_s for r in results_after if r.completion_time_s is not None]
    out_of_reach = [index for index, gap in enumerate(gaps_before) if gap > tolerance_m]
    print(f"before: {sum(r.reached for r in results_before)}/{total} targets in {args.before_s:g} s")
    print(
        f"  sphere points out of reach (gap > {tolerance_m * 100:g} cm): "
        f"{len(out_of_reach)}/{len(points)}: {out_of_reach}"
    )
    print(f"  gaps [cm]: {[round(gap * 100, 1) for gap in gaps_before]}")
    print(
        f"after (rotation gain {gains.rotation_gain:.3f}, translation gain {gains.translation_gain:.3f}): "
        f"{sum(r.reached for r in results_after)}/{total} targets, median {np.median(times_after):.2f} s, "
        f"worst gap {max(gaps_after) * 100:.3f} cm"
    )
    figure, (left, right) = plt.subplots(1, 2, figsize=(11, 4))
    index = np.arange(len(points))
    left.bar(index - 0.2, np.array(gaps_before) * 100, 0.4, label="before (paper's link)")
    left.bar(index + 0.2, np.array(gaps_after) * 100, 0.4, label="after range-calibrate")
    left.axhline(tolerance_m * 100, color="k", linestyle="--", linewidth=1, label="tolerance")
    left.set_xlabel("sphere point")
    left.set_ylabel("nearest the body can put the tip [cm]")
    left.set_title("Reach within a 6.9/4.6/3.4 deg, 2 cm range")
    left.legend(fontsize=8)
    reached = [r.index + 1 for r in results_after if r.reached]
    right.bar(reached, times_after, color="tab:orange")
    right.set_xlabel("target")
    right.set_ylabel("completion time [s]")
    right.set_title(
        f"Body mode after: {len(reached)}/{total} reached; before: "
        f"{sum(r.reached for r in results_before)}/{total} in {args.before_s:g} s"
    )
    figure.tight_layout()
    figure.savefig(args.out, dpi=80)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
