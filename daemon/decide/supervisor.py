"""The safety state machine: disarmed -> armed -> stopping -> disarmed | fault.

::

    disarmed --arm (checks pass)--> armed
    armed --stop / disarm / stale input / limit fault--> stopping --ramp done--> disarmed (latched)
    armed | stopping --fault (controlled)--> stopping --ramp done--> fault
    any --fault (immediate: robot error, watchdog while armed or stopping)--> fault
    fault --disarm (the cause is gone)--> disarmed
    disarmed | fault --loop stall (watchdog)--> the same status; the stall counted

The daemon always starts ``disarmed``; nothing but an explicit ``arm`` (a command from Zenoh, the
command line, a joystick button or the simulated participant) leads to ``armed``, and every stop
latches: after a stop the arm stays still until the operator arms again with fresh inputs. The
reason of the last stop stays visible (``stop_reason``) until the next arm.

A watchdog expiry (the control loop did not tick in time) means what the status says
(:meth:`SafetySupervisor.loop_stalled`): armed or stopping, the arm may have kept a speed through the
stall, an immediate fault (``watchdog_expired``) for the operator to acknowledge; disarmed or in
fault, the arm had zero and ``Stop()`` and nothing was to move, so the stall is counted and logged
(``still_stalls``, and once it is over, its length in ``longest_still_stall_s``), not a fault.

Pure and clock-free: the pipeline tells it what happened and when; it owns no I/O.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

from common.reasons import LoopReason
from common.vocabulary import Status

log = logging.getLogger("bodylink.safety")


@dataclass(frozen=True, slots=True)
class Transition:
    """A status change, for the log and the recording.

    Attributes:
        t_s: daemon time [s]. before / after: the statuses. reason: why.
    """

    t_s: float
    before: Status
    after: Status
    reason: str


class SafetySupervisor:
    """Holds the status and the reason of the last stop or fault."""

    def __init__(self) -> None:
        self.status: Status = "disarmed"
        self.stop_reason: str | None = None
        self._after_stop: Status = "disarmed"
        self.stop_started_s: float | None = None
        self.transitions: list[Transition] = []
        self.transition_count = 0
        self.stalls = 0  # every watchdog expiry, whatever it meant
        self.still_stalls = 0
        self.longest_still_stall_s = 0.0
        self.stalls_ended = 0
        self._stall_status: Status | None = None  # the status the stall going on was judged in

    @property
    def moving_allowed(self) -> bool:
        """True only while armed: the only status in which a non-zero target may be commanded."""
        return self.status == "armed"

    def _go(self, status: Status, reason: str, now_s: float) -> None:
        if status == self.status:
            return
        transition = Transition(now_s, self.status, status, reason)
        self.transitions.append(transition)
        self.transition_count += 1
        del self.transitions[:-100]  # bounded: the recording keeps the full history
        level = {"armed": logging.INFO, "disarmed": logging.INFO, "stopping": logging.WARNING}.get(
            status, logging.ERROR
        )
        log.log(level, "%s -> %s: %s (t=%.3f s)", self.status, status, reason, now_s)
        self.status = status

    def arm(self, problems: list[str], now_s: float) -> str | None:
        """Arm if nothing stands in the way; return the refusal reason or None when armed.

        Args:
            problems: what the pipeline found against arming now (stale inputs, joystick not at
                rest, robot fault), most important first.
        """
        if self.status == "armed":
            return None
        if self.status == "fault":
            return f"fault_active:{self.stop_reason} (clear it with disarm)"
        if self.status == "stopping":
            return "stopping"
        if problems:
            return problems[0]
        self.stop_reason = None
        self._go("armed", "arm", now_s)
        return None

    def stop(self, reason: str, now_s: float) -> None:
        """Begin a controlled stop that ends disarmed (latched). No effect unless armed."""
        if self.status != "armed":
            return
        self.stop_reason = reason
        self._after_stop = "disarmed"
        self.stop_started_s = now_s
        self._go("stopping", reason, now_s)

    def fault(self, reason: str, now_s: float, immediate: bool) -> None:
        """A fault: a controlled stop that ends in ``fault`` or, if ``immediate``, ``fault`` now.

        Immediate faults are those where commanding a ramp is pointless or impossible (the robot
        adapter failed, the watchdog already stopped the arm). The first fault's reason is kept.
        """
        if self.status == "fault":
            return
        if self.status == "stopping" and self._after_stop == "fault" and not immediate:
            return
        self.stop_reason = reason
        if immediate or self.status == "disarmed":
            self._go("fault", reason, now_s)
            return
        self._after_stop = "fault"
        if self.status == "armed":
            self.stop_started_s = now_s
        self._go("stopping", reason, now_s)

    def loop_stalled(self, stall_s: float, now_s: float) -> bool:
        """The loop watchdog found no tick for ``stall_s`` [s]; return True if that is a fault.

        Armed or stopping: the immediate fault ``watchdog_expired`` (the watchdog thread has already
        stopped the robot). Disarmed or in fault: the arm was commanded zero and stopped before the
        stall, so there was nothing to stop: the stall is counted (``still_stalls``, the longest in
        ``longest_still_stall_s``) and logged, and the status stays.
        """
        self.stalls += 1
        self._stall_status = self.status
        if self.status in ("armed", "stopping"):
            self.fault(LoopReason.WATCHDOG_EXPIRED, now_s, immediate=True)
            return True
        self.still_stalls += 1
        self.longest_still_stall_s = max(self.longest_still_stall_s, stall_s)
        log.warning(
            "control loop stalled (%.3f s so far) while %s: no fault, the arm was still (stall %d)",
            stall_s, self.status, self.still_stalls,
        )  # fmt: skip
        return False

    def stall_ended(self, stall_s: float) -> None:
        """The loop ticks again after a stall the watchdog reported; it lasted ``stall_s`` [s]."""
        status, self._stall_status = self._stall_status, None
        self.stalls_ended += 1
        if status in ("disarmed", "fault"):
            self.longest_still_stall_s = max(self.longest_still_stall_s, stall_s)
        log.warning(
            "control loop stall over after %.3f s (while %s; longest while still %.3f s)",
            stall_s, status, self.longest_still_stall_s,
        )  # fmt: skip

    def stop_complete(self, now_s: float) -> None:
        """The ramp reached zero and the robot was told to stop."""
        if self.status == "stopping":
            self._go(self._after_stop, f"stopped:{self.stop_reason}", now_s)
            self.stop_started_s = None

    def clear_fault(self, problems: list[str], now_s: float) -> str | None:
        """The operator's acknowledgement of a fault (the ``disarm`` command): back to disarmed if
        the robot is healthy again; return the refusal reason otherwise."""
        if self.status != "fault":
            return None
        if problems:
            return problems[0]
        self._go("disarmed", f"fault_cleared:{self.stop_reason}", now_s)
        return None
