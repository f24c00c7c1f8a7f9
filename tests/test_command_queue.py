"""The command queue between every command source and the control loop: FIFO, bounded, thread-safe."""

from __future__ import annotations

import threading

import pytest
from hypothesis import given
from hypothesis import strategies as st

from daemon.commands.queue import CommandQueue, CommandReply
from protocol.keys import COMMANDS


def test_drain_returns_the_requests_oldest_first_and_empties_the_queue() -> None:
    queue = CommandQueue()
    queue.submit("arm", origin="button")
    queue.submit("mode", "body", origin="zenoh")
    queue.submit("stop")
    drained = queue.drain()
    assert [(r.name, r.argument, r.origin) for r in drained] == [
        ("arm", None, "button"),
        ("mode", "body", "zenoh"),
        ("stop", None, "local"),
    ]
    assert all(r.reply is None for r in drained)
    assert queue.drain() == []
    assert queue.refused == 0


def test_an_unknown_command_is_refused_at_once_and_never_reaches_the_loop() -> None:
    queue = CommandQueue()
    request = queue.submit("self_destruct", origin="zenoh")
    assert request.wait(0.0) == CommandReply(False, "unknown", "unknown_command:self_destruct")
    assert queue.drain() == []
    assert queue.refused == 1


def test_a_full_queue_refuses_instead_of_growing() -> None:
    queue = CommandQueue(max_pending=2)
    first, second = queue.submit("arm"), queue.submit("disarm")
    overflow = queue.submit("stop")
    assert overflow.wait(0.0) == CommandReply(False, "unknown", "command_queue_full")
    assert first.reply is None and second.reply is None
    assert queue.refused == 1
    assert [r.name for r in queue.drain()] == ["arm", "disarm"]
    assert queue.submit("stop").reply is None  # room again after the loop drained


def test_wait_without_an_answer_returns_none() -> None:
    request = CommandQueue().submit("arm")
    assert request.wait(0.0) is None
    assert request.reply is None


@pytest.mark.realtime  # a thread, a bounded wait
def test_the_loop_thread_answer_wakes_the_waiting_submitter() -> None:
    queue = CommandQueue()
    request = queue.submit("arm", origin="zenoh")

    def loop() -> None:
        for pending in queue.drain():
            pending.answer(CommandReply(True, "armed"))

    thread = threading.Thread(target=loop)
    thread.start()
    assert request.wait(5.0) == CommandReply(True, "armed")
    thread.join()


@pytest.mark.realtime  # threads
def test_concurrent_submitters_lose_and_duplicate_nothing() -> None:
    queue = CommandQueue(max_pending=10_000)
    threads_n, per_thread = 8, 200
    drained: list[str] = []
    done = threading.Event()

    def submitter(index: int) -> None:
        for k in range(per_thread):
            queue.submit("stop", origin=f"{index}:{k}")

    def loop() -> None:  # drains while the submitters run, like the control loop's ticks
        while not done.is_set():
            drained.extend(r.origin for r in queue.drain())
        drained.extend(r.origin for r in queue.drain())

    drainer = threading.Thread(target=loop)
    drainer.start()
    submitters = [threading.Thread(target=submitter, args=(i,)) for i in range(threads_n)]
    for thread in submitters:
        thread.start()
    for thread in submitters:
        thread.join()
    done.set()
    drainer.join()
    assert sorted(drained) == sorted(f"{i}:{k}" for i in range(threads_n) for k in range(per_thread))
    for i in range(threads_n):  # each submitter's own requests stay in order
        mine = [origin for origin in drained if origin.startswith(f"{i}:")]
        assert mine == [f"{i}:{k}" for k in range(per_thread)]
    assert queue.refused == 0


@pytest.mark.slow
@given(
    st.lists(st.one_of(st.sampled_from((*COMMANDS, "bogus")), st.just("<drain>")), max_size=60),
    st.integers(min_value=1, max_value=8),
)
def test_the_queue_behaves_like_a_bounded_fifo(operations: list[str], max_pending: int) -> None:
    queue = CommandQueue(max_pending=max_pending)
    model: list[str] = []
    refused = 0
    for operation in operations:
        if operation == "<drain>":
            assert [r.name for r in queue.drain()] == model
            model = []
            continue
        request = queue.submit(operation)
        if operation not in COMMANDS or len(model) >= max_pending:
            refused += 1
            assert request.reply is not None and not request.reply.accepted
        else:
            model.append(operation)
            assert request.reply is None
    assert [r.name for r in queue.drain()] == model
    assert queue.refused == refused
