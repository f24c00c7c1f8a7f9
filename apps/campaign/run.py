"""``bodylink campaign``: the study in silico, N simulated participants, then the analysis.

Each participant is a whole study session (``bodylink session start --clock sim``: familiarisation,
the schedule's trials, the paper's seven by default, rests; :mod:`apps.session_cli`), with the
campaign's mobility profile (:mod:`apps.campaign.profiles`), run in a process of its own (a pool of ``jobs``
processes, one fresh process per participant), its parameters and traits in its config (so its
recordings hold them, and a resumed session is the same participant). The campaign folder holds::

    DIR/participants.csv        every participant's seed, parameters and traits (simulated: yes)
    DIR/questionnaires.csv      their simulated answers (simulated: yes)
    DIR/configs/SIM01.yaml      each participant's config (the campaign's base, then its own keys)
    DIR/sessions/SIM01/         each session folder (session.json, config.yaml, run-001.mcap)
    DIR/sessions/SIM01.log      what the session printed
    DIR/report.md, *.csv, ...   the analysis of every session (bodylink analyze)
"""

from __future__ import annotations

import concurrent.futures
import csv
import multiprocessing
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml
from tqdm import tqdm

from apps.analysis.analyze import Analysis, analyze
from apps.analysis.questionnaire import write_questionnaires
from apps.campaign.answers import simulated_answers
from apps.campaign.population import SimulatedParticipant, draw_population
from apps.campaign.profiles import mobility_overrides

BASE_OVERRIDES: dict[str, Any] = {"zenoh": {"enabled": False}}  # parallel daemons: no shared port


class CampaignError(Exception):
    """A campaign that cannot run or whose sessions failed (the message says which)."""


@dataclass(frozen=True, slots=True)
class SessionJob:
    """What one worker process runs: a participant's session."""

    participant: SimulatedParticipant
    config_path: str
    session_dir: str
    log_path: str


def _merge(base: dict[str, Any], overrides: dict[str, Any]) -> dict[str, Any]:
    """``base`` with ``overrides`` merged in, section by section (nested mappings merged too)."""
    merged = dict(base)
    for key, value in overrides.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key] = _merge(merged[key], value)
        else:
            merged[key] = value
    return merged


def run_session(job: SessionJob) -> tuple[str, int, float]:
    """In a worker process: the participant's session, its output to its log file. Returns the
    participant, the session's exit status and its wall time [s]."""
    from apps.cli import main

    started = time.perf_counter()
    log = os.open(job.log_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    sys.stdout.flush()
    sys.stderr.flush()
    os.dup2(log, 1)  # this process is the participant's alone: its descriptors go to the log
    os.dup2(log, 2)
    os.close(log)
    argv = ["session", "start", "--participant", job.participant.participant]
    status = main([*argv, "--out", job.session_dir, "--config", job.config_path, "--clock", "sim"])
    sys.stdout.flush()
    return job.participant.participant, status, time.perf_counter() - started


def campaign(
    count: int,
    out: str | Path,
    seed: int = 0,
    jobs: int | None = None,
    sphere_targets: int | None = None,
    base_config: str | Path | None = None,
    progress: bool = True,
    schedule: Sequence[str] | None = None,
    mobility: str = "default",
    target_time_limit_s: float | None = None,
) -> Analysis:
    """Run ``count`` simulated sessions on ``jobs`` processes (None: every core), then analyse them.

    Args:
        sphere_targets: targets per trial are twice this (None: the config's, 15: the paper's 30).
        base_config: a YAML config the participants' keys are merged over (None: the defaults).
        schedule: the trials' modes (None: the config's, the paper's by default).
        mobility: a mobility profile of :mod:`apps.campaign.profiles`, merged over the base config
            (the participants' own keys go over it).
        target_time_limit_s: ``session.target_time_limit_s`` [s] (None: the config's or profile's).

    Raises:
        CampaignError: the folder holds a campaign already, or a session failed.
    """
    folder = Path(out)
    if (folder / "sessions").exists():
        raise CampaignError(f"{folder} holds a campaign already (sessions/): choose another folder")
    base: dict[str, Any] = {}
    if base_config is not None:
        base = yaml.safe_load(Path(base_config).read_text(encoding="utf-8")) or {}
    base = _merge(_merge(base, BASE_OVERRIDES), mobility_overrides(mobility))
    if sphere_targets is not None:
        base = _merge(base, {"task": {"sphere_targets": sphere_targets}})
    if schedule is not None:
        base = _merge(base, {"session": {"schedule": list(schedule)}})
    if target_time_limit_s is not None:
        base = _merge(base, {"session": {"target_time_limit_s": target_time_limit_s}})
    for sub in ("configs", "sessions"):
        (folder / sub).mkdir(parents=True, exist_ok=True)
    population = draw_population(count, seed)
    _write_participants(folder / "participants.csv", population)
    answers = [entry for p in population for entry in simulated_answers(p, seed)]
    write_questionnaires(folder / "questionnaires.csv", answers)
    jobs_list = []
    for p in population:
        config_path = folder / "configs" / f"{p.participant}.yaml"
        header = (
            f"# bodylink campaign (seed {seed}, mobility {mobility}): simulated participant {p.participant}\n"
        )
        text = yaml.safe_dump(_merge(base, p.config_overrides()), sort_keys=False)
        config_path.write_text(header + text, encoding="utf-8")
        session_dir = folder / "sessions" / p.participant
        jobs_list.append(SessionJob(p, str(config_path), str(session_dir), str(session_dir) + ".log"))
    failed = _run_all(jobs_list, jobs or os.cpu_count() or 1, progress)
    if failed:
        raise CampaignError(f"sessions failed: {', '.join(failed)} (see their logs in {folder / 'sessions'})")
    sessions = [job.session_dir for job in jobs_list]
    return analyze(
        sessions, folder, folder / "questionnaires.csv", jobs, progress=progress, simulated_participants=True
    )


def _run_all(jobs_list: list[SessionJob], workers: int, progress: bool) -> list[str]:
    """Run every session; returns the participants whose session did not end with status 0."""
    failed = []
    context = multiprocessing.get_context("spawn")  # a clean interpreter: no inherited threads or loops
    bar = tqdm(total=len(jobs_list), desc="simulated sessions", unit="participant", disable=not progress)
    with concurrent.futures.ProcessPoolExecutor(
        max_workers=min(workers, len(jobs_list)), mp_context=context, max_tasks_per_child=1
    ) as pool:
        futures = [pool.submit(run_session, job) for job in jobs_list]
        for future in concurrent.futures.as_completed(futures):
            participant, status, seconds = future.result()
            bar.set_postfix_str(f"{participant} {seconds:.0f} s")
            bar.update()
            if status != 0:
                failed.append(participant)
    bar.close()
    return sorted(failed)


def _write_participants(path: Path, population: list[SimulatedParticipant]) -> None:
    rows = [p.row() for p in population]
    with path.open("w", newline="", encoding="utf-8") as stream:
        writer = csv.DictWriter(stream, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
