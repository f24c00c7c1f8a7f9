"""The recording's timeline in the viser GUI: play, pause, a scrub slider, the speed, the events.

The slider is the time since the recording's first state [s], with a mark at every event of the run
(status changes, commands, a session's trial and target events); the events' list jumps the
timeline to the one chosen. Every frame, :meth:`TimelinePanel.frame` draws the state in force at
the playhead's time and moves the slider with it. A value the server sets on a GUI input also runs
its callbacks (with no client): those are ignored, so only a person's scrub seeks.
"""

from __future__ import annotations

from typing import Any

from apps.view.player import Playhead, Recording
from apps.view.scene import TickRate
from apps.view.server import ViewerServer

SPEEDS = ("0.25", "0.5", "1", "2", "4", "10")
MAX_MARKS = 200
"""Events marked on the slider at most (a whole session has hundreds: the list still holds them all)."""
NO_EVENT = "(jump to an event)"


class TimelinePanel:
    """Plays ``recording`` in ``view`` along ``playhead``.

    Args:
        view: the viewer's server.
        recording: the recording.
        playhead: the timeline's clock, at the recording's first state.
    """

    def __init__(self, view: ViewerServer, recording: Recording, playhead: Playhead) -> None:
        self.view = view
        self.recording = recording
        self.playhead = playhead
        self._rate = TickRate()
        self._shown_index: int | None = None
        gui = view.server.gui
        duration_s = recording.end_s - recording.start_s
        marks = tuple(event.t - recording.start_s for event in recording.events[:MAX_MARKS])
        self._labels = {f"#{i + 1} {recording.event_label(e)}": e.t for i, e in enumerate(recording.events)}
        with gui.add_folder("Timeline"):
            self._play = gui.add_button("play", color="green")
            self._pause = gui.add_button("pause", color="gray")
            self.slider = gui.add_slider(
                "time [s]", min=0.0, max=max(duration_s, 0.005), step=0.005, initial_value=0.0,
                marks=marks or None,
            )  # fmt: skip
            self._speed = gui.add_dropdown("speed", SPEEDS, initial_value="1")
            self._events = gui.add_dropdown("events", (NO_EVENT, *self._labels), initial_value=NO_EVENT)
            note = "" if recording.note is None else f"  \nread up to its damage: {recording.note}"
            gui.add_markdown(f"{len(recording.states)} states, {len(recording.events)} events{note}")
        self._play.on_click(lambda _: self.playhead.play())
        self._pause.on_click(lambda _: self.playhead.pause())
        self.slider.on_update(self._on_scrub)
        self._speed.on_update(self._on_speed)
        self._events.on_update(self._on_event)

    def _on_scrub(self, event: Any) -> None:
        if event.client is not None:  # a person moved it (the frame's own moves have no client)
            self.playhead.seek(self.recording.start_s + float(self.slider.value))

    def _on_speed(self, event: Any) -> None:
        self.playhead.set_speed(float(self._speed.value))

    def _on_event(self, event: Any) -> None:
        if event.client is not None and self._events.value in self._labels:
            self.seek(self._labels[self._events.value])

    def seek(self, t_s: float) -> None:
        """Move the timeline to ``t_s`` [s, the recording's clock]; the next frame draws that moment."""
        self.playhead.seek(t_s)

    def frame(self) -> None:
        """Draw the state at the playhead's time (if another than the one shown) and move the slider."""
        t_s = self.playhead.time_s()
        index = self.recording.index_at(t_s)
        self.slider.value = round(t_s - self.recording.start_s, 3)
        if index == self._shown_index:
            return
        state = self.recording.states[index]
        rate_hz = self._rate.add(state.t, state.seq)
        self.view.show(state, self.recording.session_at(state.t), rate_hz, None)
        self._shown_index = index
