"""The joystick guard: validation, freshness and the rest gate of joystick samples.

Pure and clock-injected like the body guard. A joystick at rest is silent (a SpaceMouse reports only
changes), so a value at rest never goes stale; a non-zero value that is not refreshed does, and so
does an unplugged device mid-motion. After any of those, after :meth:`JoystickSampleGuard.require_rest`
(the pipeline calls it on arm and on every stop) and at start, motion resumes only from rest: the
usable deflection stays zero until the device has been seen at rest (safety catalogue, mode 6).

Rotations: with ``rotations=True`` (``control.orientation.source: joystick``, where the cap's turns
move the arm) the sample's ``rotation_deflection`` passes the same checks, and "at rest" means the
translation *and* the rotation are at rest: a twisted cap is motion, it ages, it gates an arm. Without
it the rotations are not read at all (every verdict is what it was before they existed).
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Literal

import numpy as np

from adapters.base import JoystickSample
from adapters.joystick_mapping import values_at_rest
from common.arrays import FloatArray
from common.reasons import DropReason
from daemon.config.safety import AgeLimits, SafetyConfig
from daemon.sense.body_guard import (
    FUTURE_TOLERANCE_S,
    SampleRejected,
    freshness,
    frozen,
    real_number,
    real_vector_and_floats,
)

JoystickState = Literal["missing", "at_rest", "fresh", "decelerate", "zero", "lost", "unhealthy"]

JOYSTICK_DROP_REASONS = (
    DropReason.NON_FINITE,
    DropReason.OUT_OF_RANGE,
    DropReason.FUTURE_STAMP,
    DropReason.OUT_OF_ORDER,
    DropReason.INVALID,
)
"""Keys of :attr:`JoystickGuardResult.dropped` (all present from the start, at 0)."""

MAX_BUTTONS = 64
"""More buttons than this is a malformed sample (no 3D mouse has that many)."""
_HEALTH_TEXT_LIMIT = 64  # a reason is a short word; bound what reaches the status message
_STALE_STATES = frozenset({"decelerate", "zero", "lost", "unhealthy"})
_NO_ROTATION: FloatArray = frozen(np.zeros(3))  # the rotation handed out when there is none usable


@dataclass(frozen=True, slots=True)
class JoystickGuardResult:
    """The joystick guard's verdict for one tick.

    Attributes:
        deflection: the usable deflection per device axis, shape (3,), read-only: the last valid
            sample's value when ``state`` is ``fresh`` and ``needs_rest`` is false, else zeros.
        raw_at_rest: the last valid sample is at rest (True while there is none: a silent device).
        state: ``missing`` (no valid sample yet), ``at_rest`` (at rest, however old),
            ``fresh`` / ``decelerate`` / ``zero`` / ``lost`` (a non-zero value by age),
            ``unhealthy`` (the adapter reports a problem, see ``health``).
        needs_rest: motion is gated until the device is seen at rest.
        health: the adapter's reason (``"unplugged"``), None while it works.
        buttons: button states of the last valid sample, () if none.
        dropped: cumulative count of dropped samples per reason (:data:`JOYSTICK_DROP_REASONS`).
        age_s: age of the last valid sample at this tick [s], None without one.
        rotation_deflection: the usable rotation deflection per device axis, shape (3,), read-only,
            by the same rule as ``deflection``; zeros unless the guard reads rotations.
    """

    deflection: FloatArray
    raw_at_rest: bool
    state: JoystickState
    needs_rest: bool
    health: str | None
    buttons: tuple[bool, ...]
    dropped: Mapping[str, int]
    age_s: float | None
    rotation_deflection: FloatArray = field(default_factory=lambda: _NO_ROTATION)


def _buttons(values: object) -> tuple[bool, ...]:
    if type(values) is tuple and len(values) <= MAX_BUTTONS and all(type(value) is bool for value in values):
        return values  # the common case, already what the loop below would build
    if not isinstance(values, Sequence) or isinstance(values, str | bytes) or len(values) > MAX_BUTTONS:
        raise SampleRejected(DropReason.INVALID)
    pressed: list[bool] = []
    for value in values:
        # A bool, or the 0 / 1 a HID report gives; anything else means a garbled report.
        if isinstance(value, bool | np.bool_) or (isinstance(value, numbers.Integral) and value in (0, 1)):
            pressed.append(bool(value))
        else:
            raise SampleRejected(DropReason.INVALID)
    return tuple(pressed)


class JoystickSampleGuard:
    """Validation, freshness and the rest gate of joystick samples.

    Args:
        safety: ``joystick_limit``, the largest accepted |deflection| per axis [full scale].
        age_limits: the joystick's age limits for a non-zero value [s].
        deadband: every axis at most this far from zero is "at rest" [full scale]; ``<=`` so that a
            zero deadband still has a rest (exact zero), like the mapping's deadband.
        rotations: the rotations drive the arm: checked, part of "at rest", handed out.
    """

    def __init__(
        self, safety: SafetyConfig, age_limits: AgeLimits, deadband: float, rotations: bool = False
    ) -> None:
        if not (math.isfinite(deadband) and 0.0 <= deadband < safety.joystick_limit):
            raise ValueError(f"deadband {deadband} must be in [0, joystick_limit {safety.joystick_limit})")
        self._limit = safety.joystick_limit
        self._limits = age_limits
        self._deadband = deadband
        self._rotations = rotations
        self._rotation: FloatArray = _NO_ROTATION  # of the last valid sample (rotations read only)
        self._dropped: dict[str, int] = dict.fromkeys(JOYSTICK_DROP_REASONS, 0)
        self._dropped_view: Mapping[str, int] | None = None  # the counters' snapshot until the next drop
        self._zero = frozen(np.zeros(3))  # the unusable deflection (read-only, so one serves every tick)
        self._last_seen: object = None
        self._last_seen_time: object = None
        self._deflection: FloatArray | None = None  # of the last valid sample
        self._at_rest = True
        self._buttons: tuple[bool, ...] = ()
        self._receive_time_s = -math.inf
        self._needs_rest = True  # at start, motion begins from rest

    def require_rest(self) -> None:
        """Gate motion until the device is seen at rest (on arm and on every stop)."""
        self._needs_rest = True

    def update(self, sample: JoystickSample | None, health: str | None, now_s: float) -> JoystickGuardResult:
        """Process ``sample`` if new, with the adapter's ``health``, at ``now_s`` [s]. Never raises."""
        try:
            now = float(now_s)
            if sample is not None and math.isfinite(now) and self._is_new(sample):
                self._process(sample, now)
            return self._result(health, now)
        except Exception:  # defensive: never an exception into the loop; gate and stop instead
            self._dropped[DropReason.INVALID] += 1
            self._dropped_view = None
            self._needs_rest = True
            return JoystickGuardResult(
                frozen(np.zeros(3)), self._at_rest, "lost", True, None, (), self._snapshot(), None
            )

    def _is_new(self, sample: object) -> bool:
        # A new object, or (for an adapter that reuses one) a changed receive stamp.
        time = getattr(sample, "receive_time_s", None)
        if sample is self._last_seen and time is self._last_seen_time:
            return False
        self._last_seen = sample
        self._last_seen_time = time
        return True

    def _process(self, sample: object, now_s: float) -> None:
        try:
            # No np.errstate (it costs more than the checks): nothing numpy does here can warn.
            deflection, deflection_floats = real_vector_and_floats(getattr(sample, "deflection"), 3)  # noqa: B009
            receive_time_s = real_number(getattr(sample, "receive_time_s"))  # noqa: B009
            buttons = _buttons(getattr(sample, "buttons", ()))
            rotation_floats: list[float] = []
            if self._rotations:
                rotation, rotation_floats = real_vector_and_floats(
                    getattr(sample, "rotation_deflection", _NO_ROTATION), 3
                )
            if receive_time_s > now_s + FUTURE_TOLERANCE_S:
                raise SampleRejected(DropReason.FUTURE_STAMP)
            for value in deflection_floats:
                if not abs(value) <= self._limit:
                    raise SampleRejected(DropReason.OUT_OF_RANGE)
            for value in rotation_floats:
                if not abs(value) <= self._limit:
                    raise SampleRejected(DropReason.OUT_OF_RANGE)
            if receive_time_s < self._receive_time_s:
                raise SampleRejected(DropReason.OUT_OF_ORDER)  # an old report must not replace a newer one
        except SampleRejected as rejected:
            self._dropped[rejected.reason] += 1
            self._dropped_view = None
            return
        except Exception:
            self._dropped[DropReason.INVALID] += 1
            self._dropped_view = None
            return
        self._deflection = frozen(deflection)
        self._at_rest = values_at_rest(deflection_floats, self._deadband)
        if self._rotations:
            self._rotation = frozen(rotation)
            self._at_rest = self._at_rest and values_at_rest(rotation_floats, self._deadband)
        self._buttons = buttons
        self._receive_time_s = receive_time_s

    def _snapshot(self) -> Mapping[str, int]:
        # One read-only copy per change of the counters, not per tick.
        view = self._dropped_view
        if view is None:
            view = self._dropped_view = MappingProxyType(dict(self._dropped))
        return view

    def _result(self, health: object, now_s: float) -> JoystickGuardResult:
        reason = None if health is None else str(health)[:_HEALTH_TEXT_LIMIT]
        has_sample = self._deflection is not None
        age_s = now_s - self._receive_time_s if has_sample else None
        state: JoystickState
        if reason is not None:
            state = "unhealthy"
        elif not has_sample:
            state = "missing"
        elif self._at_rest:
            state = "at_rest"
        else:
            state = freshness(age_s if age_s is not None else math.nan, self._limits)
        if has_sample and not self._at_rest and state in _STALE_STATES:
            self._needs_rest = True
        elif self._at_rest and reason is None:
            # Seen at rest, or never deflected at all (a SpaceMouse is silent until touched: its
            # first push after the start must count).
            self._needs_rest = False
        deflection = self._deflection
        rotation = self._rotation
        if deflection is None or state != "fresh" or self._needs_rest:
            deflection = self._zero
            rotation = _NO_ROTATION
        return JoystickGuardResult(
            deflection, self._at_rest, state, self._needs_rest, reason, self._buttons, self._snapshot(),
            age_s, rotation,
        )  # fmt: skip
