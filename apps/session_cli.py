"""``bodylink session``: run a study session, resume it after a crash, and the experimenter's commands.

    bodylink session start --participant ID --out DIR [--config PATH] [--clock real|sim]
    bodylink session resume DIR [--clock real|sim]
    bodylink session next|abort|redo|keep [--config PATH | --session DIR] [--timeout S]
    bodylink session gain [next|VALUE] [--config PATH | --session DIR] [--timeout S]

A session folder DIR holds ``session.json`` (the manifest, :mod:`daemon.session.manifest`),
``config.yaml`` (the effective configuration, which a resume uses) and one MCAP recording per daemon
run: ``run-001.mcap``, then ``run-002.mcap`` after a resume, ... Within a recording the trials are
found by their events (``bodylink/events``, kinds ``session``, ``familiarisation``, ``gain``,
``trial``, ``target``) and the session messages (``bodylink/session``); the manifest says which file
and which time span holds each attempt at each trial.

One daemon serves the whole session (or what remains of it after a resume). ``--clock sim`` runs it
with the simulated participant and a simulated experimenter, who starts each trial after
``session.simulated_rest_s``, as fast as the CPU allows, and ends when the session is done;
``--clock real`` runs until the session is done or SIGTERM (a trial under way is then
``interrupted`` and runs again at the resume).

A daemon holds an exclusive ``flock`` on the session folder itself for its whole run (no lock file:
the folder holds only the session's files), so a second ``start`` or ``resume`` of the folder is
refused while it runs; the kernel releases the lock when the process ends, however it ends.

The lines printed for the experimenter (a trial's start and end, ...) are queued inside the tick
and printed between ticks, only as far as stdout takes them at once: a stdout that blocks never
stalls the loop (lines beyond :data:`PRINT_QUEUE_LINES` are dropped and counted), and a broken one
(a closed pipe) is given up while the session runs on.
"""

from __future__ import annotations

import argparse
import asyncio
import datetime
import fcntl
import logging
import os
import select
import signal
import sys
from collections import deque
from collections.abc import Callable, Coroutine
from pathlib import Path
from typing import Any

import yaml

from adapters.base import AdapterError
from apps.commands.cli import DEFAULT_TIMEOUT_S, send_and_print
from apps.participant.experimenter import SimulatedExperimenter
from apps.participant.operator import SessionPlan, SimulatedOperator
from daemon.clock import Clock, MonotonicClock, SimulatedClock
from daemon.config import Config, ConfigError, load_config
from daemon.report.zenoh_session import ZenohError
from daemon.runtime import Daemon, StartupError
from daemon.session.manifest import (
    CONFIG_NAME,
    MANIFEST_NAME,
    Manifest,
    ManifestError,
    ManifestWriter,
    RunEntry,
    mark_interrupted,
    new_manifest,
    read_manifest,
    write_manifest,
)
from daemon.session.session_task import SessionTask
from protocol.keys import Keys
from protocol.session import SessionMessage, encode_session

EXIT_OK = 0
EXIT_FAILURE = 1
EXIT_CONFIG = 2
SESSION_TOPIC = "bodylink/session"
REPEAT_S = 1.0  # the latest session message is put on Zenoh again this often, for a late headset [s]
FLUSHED_KINDS = ("session", "familiarisation", "trial")  # events that reach the disk at once
PRINTED_KINDS = ("session", "familiarisation", "trial")
EXPERIMENTER_COMMANDS = ("next", "abort", "redo", "gain", "keep")
PRINT_QUEUE_LINES = 256  # lines waiting for a slow stdout; older ones are dropped past this
log = logging.getLogger("bodylink.session")

_HELP = {
    "next": "start the next trial (in a rest)",
    "abort": "abort the trial under way (controlled stop; the trial is pending again)",
    "redo": "repeat the last completed trial (in a rest)",
    "gain": "familiarisation: switch to the next joystick gain, or to a listed value",
    "keep": "familiarisation: keep the current joystick gain for the whole session",
}


def add_parsers(subparsers: Any) -> None:
    """Add ``session`` and its verbs to ``bodylink``'s ``add_subparsers()`` object."""
    session = subparsers.add_parser("session", help="run the paper's study session for one participant")
    verbs = session.add_subparsers(dest="session_command", required=True)
    start = verbs.add_parser("start", help="start a new session in a new folder")
    start.add_argument("--participant", required=True, help="the participant's id (letters, digits, _.-)")
    start.add_argument("--out", required=True, help="the session folder (refused if it holds a session)")
    start.add_argument("--config", help="YAML config (default: the built-in loopback config)")
    resume = verbs.add_parser("resume", help="resume the session of a folder (after a crash or a stop)")
    resume.add_argument("folder", help="the session folder")
    # The session's own config.yaml is used: bodylink's main() loads --config, which is absent here.
    resume.set_defaults(config=None)
    for parser in (start, resume):
        parser.add_argument(
            "--clock",
            choices=("real", "sim"),
            default="real",
            help="real: monotonic time; sim: simulated participant and experimenter, as fast as possible",
        )
    for name in EXPERIMENTER_COMMANDS:
        verb = verbs.add_parser(name, help=_HELP[name])
        if name == "gain":
            verb.add_argument("value", nargs="?", default=None, help="next (default) or a listed gain [m/s]")
        where = verb.add_mutually_exclusive_group()
        where.add_argument("--config", help="the daemon's YAML config (its zenoh section)")
        where.add_argument("--session", dest="session_folder", help="a session folder: its config.yaml")
        verb.add_argument(
            "--timeout",
            type=float,
            default=DEFAULT_TIMEOUT_S,
            help=f"seconds to wait for the daemon (default: {DEFAULT_TIMEOUT_S:g})",
        )


def run(config: Config, args: argparse.Namespace, restore_signals: bool = True) -> int:
    """Run ``bodylink session <verb>``; return the exit status."""
    verb = args.session_command
    if verb in EXPERIMENTER_COMMANDS:
        if args.session_folder is not None:
            try:
                config = load_config(Path(args.session_folder) / CONFIG_NAME)
            except ConfigError as error:
                print(f"bodylink: invalid config\n{error}", file=sys.stderr)
                return EXIT_CONFIG
        return send_and_print(config, verb, getattr(args, "value", None), args.timeout)
    if verb == "start":
        return _start(config, Path(args.out), args.participant, args.clock, restore_signals)
    return _resume(Path(args.folder), args.clock, restore_signals)


def _start(config: Config, folder: Path, participant: str, clock: str, restore_signals: bool) -> int:
    try:
        manifest = new_manifest(participant, config.session, _utc_now())
    except ManifestError as error:
        print(f"bodylink: {error}", file=sys.stderr)
        return EXIT_CONFIG
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        print(f"bodylink: {folder} cannot hold a session: {error}", file=sys.stderr)
        return EXIT_FAILURE
    lock = _lock_or_say(folder, "", f"{folder} cannot hold a session")
    if lock is None:
        return EXIT_FAILURE
    try:
        refusal = _held_session(folder)
        if refusal is not None:
            print(f"bodylink: {refusal}", file=sys.stderr)
            return EXIT_FAILURE
        kept = config.model_copy(update={"record": config.record.model_copy(update={"path": None})})
        text = yaml.safe_dump(kept.model_dump(mode="json"), sort_keys=False)
        try:
            (folder / CONFIG_NAME).write_text(
                f"# bodylink session {participant}: the effective config\n{text}"
            )
        except OSError as error:
            print(f"bodylink: {folder / CONFIG_NAME} not written: {error}", file=sys.stderr)
            return EXIT_FAILURE
        return _run_session(folder, manifest, config, clock, restore_signals)
    finally:
        os.close(lock)


def _held_session(folder: Path) -> str | None:
    """Why ``folder`` cannot take a new session (its manifest, its config or recordings; the whole
    refusal, naming the folder), None if it can."""
    if (folder / MANIFEST_NAME).exists():
        try:
            held = f"{MANIFEST_NAME} of participant {read_manifest(folder).participant}"
        except ManifestError:
            held = f"a {MANIFEST_NAME}"
        return (
            f"{folder} holds a session already ({held}): resume it with "
            f"`bodylink session resume {folder}`, or choose another folder"
        )
    if (folder / CONFIG_NAME).exists():  # a start writes its own: it would replace this one
        return (
            f"{folder} holds a {CONFIG_NAME} already (a start would overwrite it with its own): "
            "choose another folder, or move that file out of it"
        )
    recordings = sorted(folder.glob("run-*.mcap"))
    if recordings:
        return f"{folder} holds recordings already ({recordings[0].name}): choose another folder"
    return None


class FolderInUse(Exception):
    """The session folder is locked by another process (a daemon running its session)."""


def _lock_folder(folder: Path) -> int:
    """Lock ``folder`` (exclusive ``flock`` on the directory itself, not blocking); returns the
    descriptor that holds the lock until it is closed (or the process ends).

    Raises:
        FolderInUse: another process holds it (the message names the folder).
        OSError: the folder cannot be opened (missing, not a folder, no permission).
    """
    descriptor = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)  # not inherited by a child (PEP 446)
    try:
        fcntl.flock(descriptor, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(descriptor)
        # flock does not say who holds it.
        raise FolderInUse(
            f"{folder} is in use by another bodylink session (pid unknown): wait for it to end "
            "(or stop it), then try again"
        ) from None
    except BaseException:
        os.close(descriptor)
        raise
    return descriptor


def _lock_or_say(folder: Path, in_use_prefix: str, failed: str) -> int | None:
    """The folder's lock (:func:`_lock_folder`), or None after saying why not on stderr: a folder
    in use (its message after ``in_use_prefix``), or one that cannot be opened (after ``failed``)."""
    try:
        return _lock_folder(folder)
    except FolderInUse as error:
        print(f"bodylink: {in_use_prefix}{error}", file=sys.stderr)
    except OSError as error:
        print(f"bodylink: {failed}: {error}", file=sys.stderr)
    return None


def _resume(folder: Path, clock: str, restore_signals: bool) -> int:
    lock: int | None = None
    if folder.is_dir():  # otherwise read_manifest says there is no session there
        lock = _lock_or_say(folder, "cannot resume: ", f"cannot resume {folder}")
        if lock is None:
            return EXIT_FAILURE
    try:
        return _resume_locked(folder, clock, restore_signals)
    finally:
        if lock is not None:
            os.close(lock)


def _resume_locked(folder: Path, clock: str, restore_signals: bool) -> int:
    try:
        manifest = read_manifest(folder)
        config = load_config(folder / manifest.config_file)
    except (ManifestError, ConfigError) as error:
        print(f"bodylink: cannot resume {folder}: {error}", file=sys.stderr)
        return EXIT_CONFIG
    if manifest.done:
        _say(f"bodylink: the session in {folder} is complete: nothing to resume")
        return EXIT_OK
    cut = mark_interrupted(manifest)
    if cut:
        _say(f"resuming {folder}: interrupted, to run again from the start: {', '.join(cut)}")
    return _run_session(folder, manifest, config, clock, restore_signals)


def _say(line: str) -> bool:
    """Print ``line`` on stdout (outside the tick: this may block); False if stdout failed (then
    it is pointed at /dev/null, so that the interpreter's last flush at exit does not fail too)."""
    try:
        print(line, flush=True)
        return True
    except OSError as error:
        log.warning("stdout failed (%s): the session's lines are no longer printed", error)
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
            os.close(devnull)
        except (AttributeError, OSError, ValueError):  # not a file (a test's stream)
            pass
        return False


def _writable_now(stream: Any) -> bool:
    """Whether a short line written to ``stream`` now does not block (a pipe or terminal with room)."""
    try:
        descriptor = stream.fileno()
        return bool(select.select([], [descriptor], [], 0)[1])
    except (AttributeError, OSError, ValueError):  # not a file (a test's stream): just print
        return True


class _Printer:
    """The lines for the experimenter: queued inside the tick, printed between ticks.

    Attributes:
        dropped: lines never printed (stdout broken, or lagging by more than the queue holds).
        broken: stdout failed once: nothing more is printed.
    """

    def __init__(self, limit: int = PRINT_QUEUE_LINES) -> None:
        self._lines: deque[str] = deque(maxlen=limit)
        self.dropped = 0
        self.broken = False

    def queue(self, line: str) -> None:
        """Inside the tick: never blocks, never raises."""
        if self.broken or len(self._lines) == self._lines.maxlen:
            self.dropped += 1  # a full deque drops its oldest line on append
        if not self.broken:
            self._lines.append(line)

    def drain(self, wait: bool = False) -> None:
        """Print the queued lines: as far as stdout takes them at once, or (``wait``, after the
        loop) all of them."""
        while self._lines and not self.broken:
            if not wait and not _writable_now(sys.stdout):
                return  # the next tick tries again
            self.say(self._lines.popleft())

    def say(self, line: str) -> None:
        """Print ``line`` now (outside the tick), unless stdout failed already."""
        if self.broken or not _say(line):
            self.broken = True
            self.dropped += 1 + len(self._lines)
            self._lines.clear()


class _Outputs:
    """Where the session's events and messages go: the run's recording, Zenoh, the simulated people."""

    def __init__(self, printer: _Printer) -> None:
        self.printer = printer
        self.daemon: Daemon | None = None
        self.observers: list[Callable[[SessionMessage], None]] = []
        self._channel: int | None = None
        self._publisher: Any = None
        self._last: SessionMessage | None = None
        self._last_put_s = 0.0
        self.errors = 0

    def attach(self, daemon: Daemon) -> None:
        self.daemon = daemon
        if daemon.recorder is not None:
            self._channel = daemon.recorder.channel(SESSION_TOPIC, "bodylink.SessionMessage", SessionMessage)
        if daemon.config.zenoh.enabled:
            import zenoh

            # The daemon's own Zenoh session (one per process), as the state publisher uses it.
            session = daemon.zenoh_session()
            self._publisher = session.declare_publisher(
                Keys(daemon.config.zenoh.prefix).session,
                encoding=zenoh.Encoding.APPLICATION_JSON,
                congestion_control=zenoh.CongestionControl.DROP,
            )

    def close(self) -> None:
        if self._publisher is not None:
            try:
                self._publisher.undeclare()
            except Exception as error:  # the session may be closing already
                log.debug("session publisher: %s", error)
            self._publisher = None

    def event(self, kind: str, detail: str, t_s: float) -> None:
        """Runs inside the tick: the line for the experimenter is only queued (printed between ticks)."""
        daemon = self.daemon
        if daemon is not None and daemon.recorder is not None:
            daemon.recorder.write_event(kind, detail, t_s, flush_now=kind in FLUSHED_KINDS)
        if kind in PRINTED_KINDS:
            self.printer.queue(f"[{t_s:9.2f} s] {kind} {detail}")

    def publish(self, message: SessionMessage, t_s: float) -> None:
        """Runs inside the tick: never raises."""
        self._last = message
        try:
            payload = encode_session(message)
            daemon = self.daemon
            if daemon is not None and daemon.recorder is not None:
                daemon.recorder.write(self._channel, payload, t_s)
            self._put(payload, t_s)
        except Exception as error:
            self._failed(error)
        for observer in self.observers:
            try:
                observer(message)
            except Exception as error:
                self._failed(error)

    def repeat(self, now_s: float) -> None:
        if self._last is not None and now_s - self._last_put_s >= REPEAT_S:
            try:
                self._put(encode_session(self._last), now_s)
            except Exception as error:
                self._failed(error)

    def _put(self, payload: bytes, now_s: float) -> None:
        self._last_put_s = now_s
        if self._publisher is not None:
            self._publisher.put(payload)

    def _failed(self, error: Exception) -> None:
        self.errors += 1
        if self.errors == 1:
            log.error("session message not delivered: %s", error)


def simulated_operator(daemon: Daemon) -> SimulatedOperator | None:
    """The loopback backend's simulated participant (shared by its body and joystick sources),
    None when the inputs are real devices."""
    operator = daemon.adapter_context.find_shared("simulated_operator")
    return operator if isinstance(operator, SimulatedOperator) else None


def _run_session(
    folder: Path, manifest: Manifest, config: Config, clock_name: str, restore_signals: bool
) -> int:
    run_file = f"run-{len(manifest.runs) + 1:03d}.mcap"
    manifest.runs.append(
        RunEntry(file=run_file, started_utc=_utc_now(), clock="sim" if clock_name == "sim" else "real")
    )
    write_manifest(folder, manifest)
    record = config.record.model_copy(update={"path": str(folder / run_file)})
    run_config = config.model_copy(update={"record": record})
    printer = _Printer()
    outputs = _Outputs(printer)
    writer = ManifestWriter(folder)
    task = SessionTask(
        manifest,
        run_config,
        run_file,
        emit=outputs.event,
        publish=outputs.publish,
        manifest_sink=writer.submit,
    )
    clock: Clock = SimulatedClock() if clock_name == "sim" else MonotonicClock(config.loop.spin_s)
    previous = {signum: signal.getsignal(signum) for signum in (signal.SIGINT, signal.SIGTERM)}
    try:
        with Daemon(run_config, clock, task=task) as daemon:
            outputs.attach(daemon)
            _run_loop(daemon, task, outputs, clock_name)
            task.end_run(clock.now())
            outputs.close()
    except (AdapterError, ZenohError, StartupError, ValueError, OSError) as error:
        writer.close()
        printer.drain(wait=True)
        if task.last_message is None:  # the daemon never ticked: this run left no recording to list
            manifest.runs.pop()
            write_manifest(folder, manifest)
        print(f"bodylink: {error}", file=sys.stderr)
        return EXIT_FAILURE
    finally:
        writer.close()
        if restore_signals:
            for signum, handler in previous.items():
                signal.signal(signum, handler)
    write_manifest(folder, task.manifest)  # the final state, before the process exits
    printer.drain(wait=True)  # the last lines (the end of the run's trial)
    final = task.manifest
    complete = sum(trial.status == "complete" for trial in final.trials)
    gain = "none kept" if final.gain_m_s is None else f"{final.gain_m_s:g} m/s"
    trials = f"{complete}/{len(final.trials)} trials complete"
    printer.say(
        f"session {folder}: participant {final.participant}, {trials}, gain {gain}; this run: {run_file}"
    )
    if printer.dropped:
        log.warning("%d lines for the experimenter not printed (stdout failed or lagged)", printer.dropped)
    if writer.errors:
        print(f"bodylink: {writer.errors} manifest writes failed (see the log)", file=sys.stderr)
    return EXIT_OK


def _run_loop(daemon: Daemon, task: SessionTask, outputs: _Outputs, clock_name: str) -> None:
    session = daemon.config.session
    operator = simulated_operator(daemon)
    if operator is not None:
        operator.join_session(SessionPlan(session.simulated_familiarisation_s, session.simulated_gain_index))
        outputs.observers.append(operator.observe_session)
    experimenter: SimulatedExperimenter | None = None
    if clock_name == "sim":
        experimenter = SimulatedExperimenter(session.simulated_rest_s, daemon.commands.submit)
        outputs.observers.append(experimenter.observe_session)

    def on_tick(now_s: float) -> None:  # after the tick, outside pipeline.step
        if experimenter is not None:
            experimenter.on_tick(now_s)
        outputs.repeat(now_s)
        outputs.printer.drain()

    def on_signal(signum: int, frame: object) -> None:
        daemon.request_stop(signal.Signals(signum).name)

    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, on_signal)
    _run_async(daemon.run(None, until_trial_done=True, on_tick=on_tick))
    # The arm is stopped: a signal during the teardown must not cut the manifest's last write short.
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, signal.SIG_IGN)


def _run_async(coroutine: Coroutine[Any, Any, Any]) -> Any:
    try:
        import uvloop
    except ImportError:  # optional, as for bodylink run
        return asyncio.run(coroutine)
    return uvloop.run(coroutine)


def _utc_now() -> str:
    return datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
