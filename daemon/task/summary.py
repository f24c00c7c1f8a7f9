"""Human and machine summaries of a trial: the live lines, the final table, the JSON summary."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from daemon.task.trial import TargetResult


def target_line(result: TargetResult, total: int) -> str:
    """One line per reached target."""
    kind = "center" if result.index % 2 == 1 else f"sphere point {result.index // 2}"
    return f"target {result.index + 1:2d}/{total} reached in {result.completion_time_s:6.2f} s  ({kind})"


def completion_statistics(results: list[TargetResult]) -> dict[str, float | int]:
    """Median, quartiles and extremes of the completion times of the reached targets [s]."""
    times = np.array([r.completion_time_s for r in results if r.completion_time_s is not None])
    stats: dict[str, float | int] = {"reached": len(times), "total": len(results)}
    if len(times):
        q1, median, q3 = np.percentile(times, [25, 50, 75])
        stats.update(
            median_s=float(median),
            q1_s=float(q1),
            q3_s=float(q3),
            min_s=float(times.min()),
            max_s=float(times.max()),
        )
    return stats


def summary_table(mode: str, results: list[TargetResult]) -> str:
    """The end-of-run table of completion times (median and quartiles per mode)."""
    stats = completion_statistics(results)
    header = f"{'mode':<9}{'reached':>9}{'median_s':>10}{'q1_s':>8}{'q3_s':>8}{'min_s':>8}{'max_s':>8}"
    reached = f"{stats['reached']}/{stats['total']}"
    if "median_s" in stats:
        numbers = "".join(
            f"{stats[k]:>{w}.2f}"
            for k, w in (("median_s", 10), ("q1_s", 8), ("q3_s", 8), ("min_s", 8), ("max_s", 8))
        )
    else:
        numbers = f"{'-':>10}{'-':>8}{'-':>8}{'-':>8}{'-':>8}"
    return f"completion time per target\n{header}\n{mode:<9}{reached:>9}{numbers}"


def summary_document(
    mode: str, robot: str, results: list[TargetResult], extra: dict[str, Any]
) -> dict[str, Any]:
    """The ``--summary`` JSON document."""
    return {
        "mode": mode,
        "robot": robot,
        "targets": [
            {
                "index": r.index,
                "position_in_world": list(r.position_in_world),
                "reached": r.reached,
                "completion_time_s": r.completion_time_s,
            }
            for r in results
        ],
        "completion_time_s": completion_statistics(results),
        **extra,
    }


def write_summary(path: str | Path, document: dict[str, Any]) -> None:
    Path(path).write_text(json.dumps(document, indent=2) + "\n", encoding="utf-8")
