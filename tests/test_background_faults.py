"""Deaths of real threads and real asyncio tasks reach the collector; cancellations do not."""

from __future__ import annotations

import asyncio
import logging
import threading

import pytest

from daemon.decide import background_faults
from daemon.decide.background_faults import BackgroundFaults

pytestmark = pytest.mark.realtime  # threads, each joined within a wall-time bound


class RecordingHook:
    """Stands in for an earlier custom ``threading.excepthook`` (and keeps pytest's out of the way)."""

    def __init__(self) -> None:
        self.names: list[str] = []

    def __call__(self, args: threading.ExceptHookArgs) -> None:
        self.names.append(args.thread.name if args.thread is not None else "")


@pytest.fixture
def previous_hook(monkeypatch: pytest.MonkeyPatch) -> RecordingHook:
    hook = RecordingHook()
    monkeypatch.setattr(threading, "excepthook", hook)
    return hook


def _die_in_thread(name: str, error: BaseException) -> None:
    def target() -> None:
        raise error

    thread = threading.Thread(target=target, name=name)
    thread.start()
    thread.join(2.0)
    assert not thread.is_alive()


def test_a_dying_thread_is_recorded_logged_and_chained(
    previous_hook: RecordingHook, caplog: pytest.LogCaptureFixture
) -> None:
    faults = BackgroundFaults()
    faults.install_thread_hook()
    try:
        with caplog.at_level(logging.ERROR, logger="bodylink.safety"):
            _die_in_thread("natnet-reader", RuntimeError("socket closed"))
    finally:
        faults.uninstall()
    taken = faults.take()
    assert [entry.name for entry in taken] == ["natnet-reader"]
    entry = taken[0]
    assert entry.summary == "RuntimeError: socket closed"
    assert entry.traceback.startswith("Traceback") and "in target" in entry.traceback
    assert entry.fault == "background_task_died:natnet-reader"
    assert "natnet-reader" in caplog.text and "socket closed" in caplog.text
    assert previous_hook.names == ["natnet-reader"]  # the earlier hook still ran
    assert faults.take() == []  # take() clears


def test_uninstall_restores_the_previous_hook(previous_hook: RecordingHook) -> None:
    faults = BackgroundFaults()
    faults.install_thread_hook()
    faults.install_thread_hook()  # idempotent: the previous hook is not lost
    assert threading.excepthook is not previous_hook
    faults.uninstall()
    assert threading.excepthook is previous_hook
    faults.uninstall()
    assert threading.excepthook is previous_hook
    _die_in_thread("after-uninstall", ValueError("x"))
    assert faults.take() == []
    assert previous_hook.names == ["after-uninstall"]


def test_context_manager_installs_and_uninstalls(previous_hook: RecordingHook) -> None:
    with BackgroundFaults() as faults:
        _die_in_thread("spacemouse", OSError("device unplugged"))
    assert threading.excepthook is previous_hook
    assert [entry.fault for entry in faults.take()] == ["background_task_died:spacemouse"]


def test_python_default_hook_is_not_run_twice(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    # The default hook prints the traceback to stderr: we already log it, so it is skipped.
    monkeypatch.setattr(threading, "excepthook", threading.__excepthook__)
    with BackgroundFaults() as faults:
        _die_in_thread("quiet", KeyError("k"))
    assert len(faults.take()) == 1
    assert "Traceback" not in capsys.readouterr().err


def test_a_task_that_raises_is_recorded(caplog: pytest.LogCaptureFixture) -> None:
    faults = BackgroundFaults()

    async def publish() -> None:
        await asyncio.sleep(0)
        raise ConnectionResetError("zenoh session closed")

    async def main() -> None:
        task = asyncio.get_running_loop().create_task(publish(), name="state-publisher")
        faults.watch(task)
        await asyncio.wait([task])
        await asyncio.sleep(0)  # done-callbacks run on the next loop iteration

    with caplog.at_level(logging.ERROR, logger="bodylink.safety"):
        asyncio.run(main())
    taken = faults.take()
    assert [entry.fault for entry in taken] == ["background_task_died:state-publisher"]
    assert taken[0].summary == "ConnectionResetError: zenoh session closed"
    assert "in publish" in taken[0].traceback
    assert "zenoh session closed" in caplog.text


def test_cancelled_and_finished_tasks_are_not_deaths() -> None:
    faults = BackgroundFaults()

    async def forever() -> None:
        await asyncio.Event().wait()

    async def short() -> int:
        await asyncio.sleep(0)
        return 1

    async def main() -> None:
        cancelled = asyncio.get_running_loop().create_task(forever(), name="cancelled")
        finished = asyncio.get_running_loop().create_task(short(), name="finished")
        faults.watch(cancelled)
        faults.watch(finished, name="renamed")
        await asyncio.sleep(0)
        cancelled.cancel()
        await asyncio.gather(cancelled, finished, return_exceptions=True)
        await asyncio.sleep(0)

    asyncio.run(main())
    assert faults.take() == []
    assert faults.total == 0


def test_watch_with_an_explicit_name() -> None:
    faults = BackgroundFaults()

    async def main() -> None:
        task = asyncio.get_running_loop().create_task(asyncio.sleep(3600), name="Task-42")
        faults.watch(task, name="recorder")
        task.cancel()
        boom = asyncio.get_running_loop().create_task(_raise(), name="Task-43")
        faults.watch(boom, name="recorder")
        await asyncio.gather(task, boom, return_exceptions=True)
        await asyncio.sleep(0)

    asyncio.run(main())
    assert [entry.name for entry in faults.take()] == ["recorder"]


async def _raise() -> None:
    raise ValueError("bad record")


def test_explicit_record_and_concurrent_takes() -> None:
    faults = BackgroundFaults()
    barrier = threading.Barrier(8)

    def worker(index: int) -> None:
        barrier.wait()
        for k in range(5):
            faults.record(f"worker-{index}", RuntimeError(f"death {k}"))

    threads = [threading.Thread(target=worker, args=(index,)) for index in range(8)]
    for thread in threads:
        thread.start()
    taken = []
    while any(thread.is_alive() for thread in threads):
        taken += faults.take()
    for thread in threads:
        thread.join()
    taken += faults.take()
    assert len(taken) == 40 == faults.total
    assert sorted({entry.name for entry in taken}) == [f"worker-{index}" for index in range(8)]
    # An error that was never raised has no traceback: the summary line is all there is.
    assert taken[0].traceback.startswith("RuntimeError: death")


def test_pending_entries_are_bounded(caplog: pytest.LogCaptureFixture) -> None:
    faults = BackgroundFaults()
    with caplog.at_level(logging.CRITICAL, logger="bodylink.safety"):
        for k in range(background_faults.MAX_PENDING + 10):
            faults.record("flood", RuntimeError(str(k)))
    assert len(faults.take()) == background_faults.MAX_PENDING
    assert faults.dropped == 10 and faults.total == background_faults.MAX_PENDING + 10
