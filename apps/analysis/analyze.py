"""``bodylink analyze``: recordings in, the paper's results section out.

The recordings are read in parallel, one per process (``jobs``, by default every core), the largest
first, with a progress bar; then the metrics, the statistics, the CSV files, the figures and the
report are made from the per-target arrays in this process.
"""

from __future__ import annotations

import multiprocessing
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from multiprocessing.pool import Pool
from pathlib import Path
from typing import Any

from tqdm import tqdm

from apps.analysis import figures
from apps.analysis.metrics import FloatArray
from apps.analysis.questionnaire import Answers, read_questionnaires
from apps.analysis.recording import FileRead, read_file
from apps.analysis.report import write_report
from apps.analysis.sources import ParticipantData, expand, merge
from apps.analysis.statistics import TestResult, paper_tests, write_tests
from apps.analysis.tables import (
    TargetRow,
    TrialCount,
    curve_bands,
    target_rows,
    trial_counts,
    write_curves,
    write_reached,
    write_targets,
    write_trials,
)


@dataclass(slots=True)
class Analysis:
    """What one analysis made and how long its parts took.

    Attributes:
        participants, rows, tests: the participants read, their targets' metrics, the tests.
        counts: per trial, its targets reached and missed.
        files: every file written.
        read_s: reading the recordings (wall time) [s]; compute_s: the rest [s].
        states: state messages in the recordings.
    """

    participants: list[ParticipantData]
    rows: list[TargetRow]
    tests: list[TestResult]
    files: list[Path] = field(default_factory=list)
    read_s: float = 0.0
    compute_s: float = 0.0
    states: int = 0
    counts: list[TrialCount] = field(default_factory=list)


def read_all(
    paths: Sequence[str], jobs: int | None = None, progress: bool = True, pool: Pool | None = None
) -> tuple[list[ParticipantData], int]:
    """The participants of ``paths`` (session folders or recordings), the recordings read on
    ``pool`` (None: a pool of ``jobs`` processes, None: every core, made for it); and the count of
    state messages read.

    Raises:
        RecordingReadError: a path or recording that cannot be read (named).
    """
    sources = expand(list(paths))
    files = [recording for source in sources for recording in source.recordings]
    order = sorted(range(len(files)), key=lambda k: -files[k].stat().st_size)  # the largest first
    reads: dict[int, FileRead] = {}
    bar = tqdm(total=len(files), desc="reading recordings", unit="file", disable=not progress)
    own = pool is None and min(_workers(jobs), len(files)) > 1
    if own:
        pool = _pool(min(_workers(jobs), len(files)))
    try:
        if pool is None:
            for k in order:
                reads[k] = read_file(files[k])
                bar.update()
        else:
            for k, read in zip(order, pool.imap(read_file, [files[k] for k in order]), strict=True):
                reads[k] = read
                bar.update()
    finally:
        if own and pool is not None:
            pool.close()
    bar.close()
    participants, k = [], 0
    for source in sources:
        participants.append(merge(source, [reads[k + n] for n in range(len(source.recordings))]))
        k += len(source.recordings)
    return participants, sum(read.states for read in reads.values())


def _workers(jobs: int | None) -> int:
    return jobs or os.cpu_count() or 1


def _pool(workers: int) -> Pool:
    # spawn: a clean interpreter per worker (the parent may hold threads: tqdm's, a daemon's).
    return multiprocessing.get_context("spawn").Pool(workers)


def analyze(
    paths: Sequence[str],
    out: str | Path,
    questionnaire_file: str | Path | None = None,
    jobs: int | None = None,
    progress: bool = True,
    simulated_participants: bool = False,
) -> Analysis:
    """Read ``paths``, compute every metric and test, and write the CSV files, figures and report
    into ``out`` (created if needed).

    Raises:
        RecordingReadError, QuestionnaireError: an input that cannot be read (named, with the line).
    """
    answers: list[Answers] = [] if questionnaire_file is None else read_questionnaires(questionnaire_file)
    started = time.perf_counter()
    pool = _pool(_workers(jobs)) if _workers(jobs) > 1 else None
    try:
        participants, states = read_all(paths, jobs, progress, pool)
        read_s = time.perf_counter() - started
        folder = Path(out)
        folder.mkdir(parents=True, exist_ok=True)
        rows = target_rows(participants)
        counts = trial_counts(participants)
        tests = paper_tests(rows, answers, counts)
        bands = curve_bands([row for row in rows if row.mode == "dual"])
        mixed_bands = curve_bands([row for row in rows if row.mode == "mixed"])
        result = Analysis(participants, rows, tests, read_s=read_s, states=states, counts=counts)
        result.files += [
            write_targets(folder / "targets.csv", rows),
            write_trials(folder / "trials.csv", rows),
            write_reached(folder / "reached.csv", counts),
            write_curves(folder / "curves.csv", bands),
            write_tests(folder / "tests.csv", tests),
        ]
        if any(row.mode == "mixed" for row in rows):
            result.files.append(write_curves(folder / "curves_mixed.csv", mixed_bands))
        for paths_drawn in _draw(pool, rows, counts, tests, answers, (bands, mixed_bands), folder):
            result.files += paths_drawn
    finally:
        if pool is not None:
            pool.close()
            pool.join()
    simulated = simulated_participants or any(data.simulated for data in participants)
    report = write_report(folder / "report.md", rows, answers, tests, list(paths), simulated, counts)
    result.files.append(report)
    result.compute_s = time.perf_counter() - started - read_s
    return result


def _draw(
    pool: Pool | None,
    rows: list[TargetRow],
    counts: list[TrialCount],
    tests: list[TestResult],
    answers: list[Answers],
    bands: tuple[dict[str, FloatArray], dict[str, FloatArray]],
    folder: Path,
) -> list[list[Path]]:
    """Every figure, on the pool's processes when there is one (each figure is a second or so of
    matplotlib, the analysis's largest cost after the reading): the paper's, and the mixed mode's
    control distribution when mixed trials are there, the targets reached when some were missed."""
    calls: list[tuple[Callable[..., list[Path]], tuple[Any, ...]]] = [
        (figures.completion_time_per_participant, (rows, tests, folder)),
        (figures.total_body_displacement, (rows, tests, folder, False)),
        (figures.total_body_displacement, (rows, tests, folder, True)),
        (figures.questionnaires, (answers, tests, folder)),
        (figures.control_distribution, (bands[0], folder)),
        (figures.completion_time_per_trial, (rows, tests, folder)),
        (figures.body_usage, (rows, tests, folder)),
    ]
    if any(row.mode == "mixed" for row in rows):
        calls.append((figures.control_distribution, (bands[1], folder, "mixed")))
    if any(count.missed for count in counts):
        calls.append((figures.targets_reached, (counts, tests, folder)))
    if pool is None:
        return [function(*arguments) for function, arguments in calls]
    pending = [pool.apply_async(function, arguments) for function, arguments in calls]
    return [result.get() for result in pending]
