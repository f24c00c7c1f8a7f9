"""A session's trial whose target can be missed: shown for a time limit without being validated.

The paper's participants reached every target, so its trial waits for each one as long as it takes
(``session.target_time_limit_s`` null, the default). A participant who cannot reach a target at all
(a simulated one whose trunk cannot lean far enough, in body mode) would hold the session there for
ever; with a limit the target is *missed* once it has been shown that long, and the next one appears
at once, as after a validation. A missed target has no completion time: it is counted apart.

:class:`daemon.task.trial.Trial` keeps its place in the targets to itself; this subclass is the one
place besides it that moves it, the same way its validation does (the next target's appearance is
this tick, no dwell carried over).
"""

from __future__ import annotations

from daemon.task.trial import TargetResult, Trial


class MissableTrial(Trial):
    """A :class:`Trial` with :meth:`overdue` and :meth:`miss` (validation is the trial's own)."""

    def overdue(self, now_s: float, time_limit_s: float | None) -> bool:
        """The current target has been shown ``time_limit_s`` [s] or longer without being validated
        (never with no limit, no target left, or before the target's first update)."""
        appeared_s = self._appeared_s
        if time_limit_s is None or self.done or appeared_s is None:
            return False
        return now_s - appeared_s + 1e-9 >= time_limit_s

    def miss(self, now_s: float) -> TargetResult:
        """Give the current target up at ``now_s`` [s]: its result (not reached), and the next target
        appears now. The caller checks there is a current target (:attr:`done` false)."""
        index = self._index
        target = self.targets_in_world[index]
        appeared_s = now_s if self._appeared_s is None else self._appeared_s
        result = TargetResult(
            index, (float(target[0]), float(target[1]), float(target[2])), False, appeared_s, None
        )
        self.results.append(result)
        self._index += 1
        self._appeared_s = now_s
        self._inside_since_s = None
        return result
