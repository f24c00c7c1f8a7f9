"""The session folder's manifest, ``session.json``: what a session is and how far it got.

The manifest names the participant, the schedule, the gains offered and the one kept, the
familiarisation, the sphere of targets, every daemon run (one MCAP recording each, ``run-001.mcap``,
``run-002.mcap`` after a resume) and, for each trial, its status and every attempt at it (which
recording holds it and its time span there, on the daemon clock of that recording).

It is rewritten after every change, atomically: a temporary file in the same folder, ``fsync``,
``os.replace`` over ``session.json``, then an ``fsync`` of the folder, so a crash at any instant leaves
either the old or the new manifest, never a torn one. :class:`ManifestWriter` does this on a thread of
its own, so the control loop that changes the session never waits for the disk.

The reader is strict: an unknown key, a missing key or a wrong type is a :class:`ManifestError` that
names the file and the key.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import threading
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from common.errors import BodylinkError
from daemon.config.session import SessionConfig, SessionMode
from daemon.session.schedule import build_schedule

MANIFEST_NAME = "session.json"
CONFIG_NAME = "config.yaml"
FORMAT: Literal["bodylink-session"] = "bodylink-session"
log = logging.getLogger("bodylink.session")

TrialStatus = Literal["pending", "running", "complete", "aborted", "interrupted"]
AttemptStatus = Literal["running", "complete", "aborted", "interrupted"]
FamiliarisationStatus = Literal["pending", "running", "complete", "interrupted", "skipped"]
TO_DO: tuple[TrialStatus, ...] = ("pending", "aborted", "interrupted")
"""The statuses of a trial still to run: never started, aborted by the experimenter, cut by a crash."""


class ManifestError(BodylinkError, ValueError):
    """A manifest that cannot be read: the message names the file and the key."""


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, validate_assignment=False)


class Attempt(_Model):
    """One run of a trial, from its start (``next`` or ``redo``) to its end."""

    status: AttemptStatus = Field(description="running | complete | aborted | interrupted")
    file: str = Field(description="the recording that holds it (a file of the session folder)")
    start_s: float = Field(description="daemon time of its start in that recording [s]")
    end_s: float | None = Field(None, description="daemon time of its end [s]; null while running")
    targets_reached: int = Field(0, ge=0, description="targets validated")
    targets_missed: int = Field(0, ge=0, description="targets given up (session.target_time_limit_s)")
    redo: bool = Field(False, description="started by the experimenter's redo of a finished trial")


class TrialEntry(_Model):
    """One trial of the schedule; its status is its last attempt's (pending before any), except that
    a trial with a complete attempt stays complete: a redo aborted or interrupted leaves it so."""

    index: int = Field(ge=0, description="position in the schedule (0-based)")
    mode: SessionMode
    name: str = Field(description='"Body 2": the mode and its rank among that mode\'s trials')
    status: TrialStatus = "pending"
    attempts: list[Attempt] = Field(default_factory=list)

    def end_attempt(self, status: AttemptStatus, end_s: float | None) -> None:
        """End the last attempt with ``status`` at daemon time ``end_s`` [s] (None: not known, a
        crash) and set the trial's status from it (see the class docstring)."""
        attempt = self.attempts[-1]
        attempt.status = status
        if end_s is not None:
            attempt.end_s = end_s
        completed = any(earlier.status == "complete" for earlier in self.attempts)
        self.status = "complete" if completed else status


class Familiarisation(_Model):
    """The practice before the first trial: joystick mode, no trial data, the gain is chosen."""

    status: FamiliarisationStatus = "pending"
    file: str | None = Field(None, description="the recording that holds it")
    start_s: float | None = None
    end_s: float | None = None
    gains_tried_m_s: list[float] = Field(default_factory=list, description="each gain switched to, in order")


class RunEntry(_Model):
    """One daemon run of the session (a start, or a resume)."""

    file: str = Field(description="its recording, in the session folder")
    started_utc: str = Field(description="wall-clock start, ISO 8601 UTC")
    clock: Literal["real", "sim"]


class Manifest(_Model):
    """The content of ``session.json``."""

    format: Literal["bodylink-session"] = FORMAT
    version: Literal[1] = 1
    participant: str = Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.\-]+$")
    created_utc: str
    config_file: str = Field(CONFIG_NAME, description="the effective configuration, in the folder")
    gains_m_s: list[float] = Field(min_length=1, description="the gains offered [m/s]")
    gain_m_s: float | None = Field(None, description="the gain kept for the session [m/s]; null: not yet")
    familiarisation: Familiarisation = Field(default_factory=Familiarisation)
    sphere_center_in_world_m: tuple[float, float, float] | None = Field(
        None, description="centre of every trial's targets (sphere_center: first_trial_arm) [m]"
    )
    last_finished: int | None = Field(
        None, description="index of the last trial completed (what redo repeats)"
    )
    trials: list[TrialEntry] = Field(min_length=1)
    runs: list[RunEntry] = Field(default_factory=list)

    @property
    def done(self) -> bool:
        return all(trial.status == "complete" for trial in self.trials)

    def next_trial(self) -> int | None:
        """The first trial of the schedule still to run, None when all are complete."""
        return next((trial.index for trial in self.trials if trial.status in TO_DO), None)


def new_manifest(participant: str, config: SessionConfig, created_utc: str) -> Manifest:
    """The manifest of a new session: every trial pending, no gain kept yet.

    Raises:
        ManifestError: the participant id is not 1-64 characters of letters, digits, ``_.-``.
    """
    trials = [TrialEntry(index=t.index, mode=t.mode, name=t.name) for t in build_schedule(config.schedule)]
    familiarisation = Familiarisation(status="pending" if config.familiarisation else "skipped")
    gain = None if config.familiarisation else config.gains_m_s[config.default_gain_index]
    try:
        return Manifest(
            participant=participant,
            created_utc=created_utc,
            gains_m_s=list(config.gains_m_s),
            gain_m_s=gain,
            familiarisation=familiarisation,
            trials=trials,
        )
    except ValidationError as error:
        raise ManifestError(f"participant {participant!r}: {_errors(error)}") from None


def mark_interrupted(manifest: Manifest) -> list[str]:
    """Before a resume: a trial or familiarisation still ``running`` was cut by a crash; it becomes
    ``interrupted`` (to be run again from its start), but a trial with a complete attempt (a redo
    was cut) stays complete. Returns the names of what runs again."""
    cut = []
    if manifest.familiarisation.status == "running":
        manifest.familiarisation.status = "interrupted"
        manifest.gain_m_s = None
        cut.append("familiarisation")
    for trial in manifest.trials:
        if trial.status != "running":
            continue
        if trial.attempts and trial.attempts[-1].status == "running":
            trial.end_attempt("interrupted", None)
        else:  # no attempt under way (not as bodylink writes it): the trial runs again
            trial.status = "interrupted"
        if trial.status == "interrupted":
            cut.append(trial.name)
    return cut


def manifest_json(manifest: Manifest) -> str:
    return json.dumps(manifest.model_dump(mode="json"), indent=2) + "\n"


def write_manifest(folder: str | os.PathLike[str], manifest: Manifest) -> Path:
    """Replace ``folder/session.json`` atomically and durably (see the module's docstring).

    Raises:
        OSError: the folder cannot be written.
    """
    directory = Path(folder)
    path = directory / MANIFEST_NAME
    temporary = directory / f".{MANIFEST_NAME}.{os.getpid()}.{threading.get_ident()}.tmp"
    data = manifest_json(manifest).encode()
    try:
        with open(temporary, "wb") as stream:
            stream.write(data)
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(temporary, path)
    except BaseException:
        with contextlib.suppress(OSError):
            temporary.unlink()
        raise
    # The rename is durable only once the folder's entry is on the disk.
    descriptor = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(descriptor)
    finally:
        os.close(descriptor)
    return path


def read_manifest(folder: str | os.PathLike[str]) -> Manifest:
    """Read ``folder/session.json`` strictly.

    Raises:
        ManifestError: no manifest there, not JSON, or a key missing, unknown or of the wrong type;
            the message names the file and the key.
    """
    path = Path(folder) / MANIFEST_NAME
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ManifestError(f"{path}: no session manifest there") from None
    except (OSError, UnicodeDecodeError) as error:
        raise ManifestError(f"{path}: cannot be read: {error}") from None
    try:
        json.loads(text)
    except json.JSONDecodeError as error:
        raise ManifestError(f"{path}: not JSON: {error}") from None
    try:
        # Strict JSON mode: "1" is not a number and true is not 1; a JSON array is a tuple.
        manifest = Manifest.model_validate_json(text, strict=True)
    except ValidationError as error:
        raise ManifestError(f"{path}: {_errors(error)}") from None
    problems = [
        f"trials[{position}].index: {trial.index} (expected {position})"
        for position, trial in enumerate(manifest.trials)
        if trial.index != position
    ]
    if problems:
        raise ManifestError(f"{path}: {'; '.join(problems)}")
    return manifest


def _errors(error: ValidationError) -> str:
    parts = []
    for item in error.errors():
        key = ".".join(str(part) if isinstance(part, str) else f"[{part}]" for part in item["loc"])
        key = key.replace(".[", "[") or "(document)"
        value = f" (got {item['input']!r})" if item["type"] != "missing" else ""
        parts.append(f"{key}: {item['msg']}{value}")
    return "; ".join(parts)


class ManifestWriter:
    """Writes the newest manifest handed to it on a thread of its own (never blocking the caller).

    Args:
        folder: the session folder.

    Attributes:
        writes: manifests written; ``errors``: writes that failed (logged; the next change retries).
    """

    def __init__(self, folder: str | os.PathLike[str]) -> None:
        self.folder = Path(folder)
        self.writes = 0
        self.errors = 0
        self._pending: Manifest | None = None
        self._closed = False
        self._condition = threading.Condition()
        self._thread = threading.Thread(target=self._run, name="bodylink-manifest", daemon=True)
        self._thread.start()

    def submit(self, manifest: Manifest) -> None:
        """Hand over a manifest (a copy the caller no longer changes); a newer one replaces an older
        one not written yet. Never raises, never blocks on the disk."""
        with self._condition:
            self._pending = manifest
            self._condition.notify()

    def close(self) -> None:
        """Write what is pending, then stop the thread."""
        with self._condition:
            self._closed = True
            self._condition.notify()
        self._thread.join()

    def _run(self) -> None:
        while True:
            with self._condition:
                while self._pending is None and not self._closed:
                    self._condition.wait()
                manifest, self._pending = self._pending, None
                closing = self._closed
            if manifest is not None:
                try:
                    write_manifest(self.folder, manifest)
                    self.writes += 1
                except Exception as error:  # logged and counted: the next change writes again
                    self.errors += 1
                    log.error("session manifest %s not written: %s", self.folder / MANIFEST_NAME, error)
            if closing and manifest is None:
                return
