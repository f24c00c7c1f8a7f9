"""The body pose guard: what a body sample must pass before the control law may use it.

Pure and clock-injected: :meth:`BodySampleGuard.update` takes whatever the source's ``latest(now_s)``
returned and the tick's time, and reads no clock. Per new sample it checks finiteness, range, the
receive stamp and the quaternion norm (then normalises), rejects tracking jumps and marker swaps
against the last good sample, and after a loss demands a run of mutually consistent frames before a
sample is used again (safety catalogue, failure modes 1 to 5). Every age is measured from receipt on
the daemon's monotonic clock, never from a sender's stamp.

The jump rule (:func:`jump_allowance`): a frame received ``dt`` after the previous valid frame may lie
at most ``min(jump_position_m + max_body_speed_m_s * dt, jump_position_cap_m)`` from the last good
one and be turned at most ``min(jump_angle_deg + max_body_turn_rate_deg_s * dt, jump_angle_cap_deg)``
from it: what a body can do in the time elapsed on the daemon clock, whatever the sender's frame
counter says (in bridge mode the sender chooses it). ``dt`` counts from the previous valid frame
*received* (accepted or rejected as a jump), not from the held reference, so a lasting marker swap is
rejected frame after frame and goes stale; it is not let in once enough time has passed.
"""

from __future__ import annotations

import math
import numbers
import struct
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Literal

import numpy as np

from adapters.base import PoseSample
from common.arrays import FloatArray
from common.reasons import DropReason
from common.rotations import norm
from daemon.config.safety import AgeLimits, SafetyConfig
from protocol.codec import POSITION_LIMIT_M

BodyState = Literal["fresh", "decelerate", "zero", "lost", "acquiring", "missing"]
Freshness = Literal["fresh", "decelerate", "zero", "lost"]

BODY_DROP_REASONS = (
    DropReason.NON_FINITE,
    DropReason.OUT_OF_RANGE,
    DropReason.QUAT_NORM,
    DropReason.FUTURE_STAMP,
    DropReason.JUMP,
    DropReason.OUT_OF_ORDER,
    DropReason.INVALID,
)
"""Keys of :attr:`BodyGuardResult.dropped` (all present from the start, at 0)."""

FUTURE_TOLERANCE_S = 1e-6
"""A receive stamp may be this much after the tick's time (float rounding of the same clock) [s]."""
_QUAT_COEFFICIENT_LIMIT = 2.0  # far beyond any near-unit quaternion; bounds the norm (no overflow)
_FLOAT64 = np.dtype(np.float64)
isfinite = math.isfinite


class SampleRejected(Exception):
    """Internal: a sample failed a check; ``reason`` is the counter it goes to."""

    def __init__(self, reason: DropReason) -> None:
        super().__init__(reason)
        self.reason = reason


def freshness(age_s: float, limits: AgeLimits) -> Freshness:
    """Classify an age [s] against ``limits``; a non-finite age is ``lost``."""
    if not math.isfinite(age_s) or age_s > limits.lost_s:
        return "lost"
    if age_s > limits.zero_s:
        return "zero"
    if age_s > limits.decelerate_s:
        return "decelerate"
    return "fresh"


def jump_allowance(safety: SafetyConfig, elapsed_s: float) -> tuple[float, float]:
    """How far [m] and how much [deg] a body frame may move from the last good one, ``elapsed_s`` [s]
    (daemon clock, clamped at 0) after the previous valid frame was received."""
    elapsed = elapsed_s if elapsed_s > 0.0 else 0.0  # NaN or negative: the narrowest
    distance_m = safety.jump_position_m + safety.max_body_speed_m_s * elapsed
    angle_deg = safety.jump_angle_deg + safety.max_body_turn_rate_deg_s * elapsed
    return min(distance_m, safety.jump_position_cap_m), min(angle_deg, safety.jump_angle_cap_deg)


def real_number(value: object) -> float:
    """``value`` as a finite float; raise :class:`SampleRejected` (``invalid`` / ``non_finite``)."""
    if type(value) is float:  # the common case, without the numbers ABC's (slow) isinstance checks
        if not isfinite(value):
            raise SampleRejected(DropReason.NON_FINITE)
        return value
    if isinstance(value, bool | np.bool_) or not isinstance(value, numbers.Real):
        raise SampleRejected(DropReason.INVALID)
    number = float(value)
    if not math.isfinite(number):
        raise SampleRejected(DropReason.NON_FINITE)
    return number


def real_vector(values: object, size: int) -> FloatArray:
    """A finite float64 copy of ``values`` of shape ``(size,)``; raise :class:`SampleRejected`."""
    return real_vector_and_floats(values, size)[0]


def real_vector_and_floats(values: object, size: int) -> tuple[FloatArray, list[float]]:
    """:func:`real_vector`, and the same values as Python floats (exact: a float64 is a float), so
    that the checks on a 3- or 4-vector run as plain comparisons, not as numpy calls (each of which
    costs more than the arithmetic on so few values)."""
    if type(values) is np.ndarray and values.shape == (size,) and values.dtype == _FLOAT64:
        vector = values.copy()  # the common case: no conversion, one copy
    else:
        array = np.asarray(values)
        if array.dtype.kind not in "fiu" or array.shape != (size,):
            raise SampleRejected(DropReason.INVALID)
        vector = np.array(array, dtype=np.float64)
    floats: list[float] = vector.tolist()
    for value in floats:
        if not isfinite(value):
            raise SampleRejected(DropReason.NON_FINITE)
    return vector, floats


def frozen(array: FloatArray) -> FloatArray:
    """``array`` made read-only: a result handed to the loop cannot alter the guard's reference."""
    array.setflags(write=False)
    return array


def _key_part(value: object) -> object:
    # Bit patterns for floats so that a NaN stamp equals itself; identity for anything odd (the
    # guard keeps the last sample, and so its attributes, alive: the id cannot be reused meanwhile).
    if value is None:
        return None
    if type(value) is float:  # the common cases first: the ABC checks below cost more
        return ("f", struct.pack("<d", value))
    if type(value) is int:
        return ("i", value)
    if isinstance(value, numbers.Integral):
        return ("i", int(value))
    if isinstance(value, numbers.Real):
        return ("f", struct.pack("<d", float(value)))
    return ("id", id(value))


@dataclass(frozen=True, slots=True)
class BodyGuardResult:
    """The body guard's verdict for one tick.

    Attributes:
        sample: the reference sample (normalised, sign-continuous), only when ``state`` is
            ``fresh`` or ``decelerate``; None otherwise.
        state: ``fresh`` / ``decelerate`` / ``zero`` / ``lost`` from the reference's age
            (against the body AgeLimits); ``acquiring`` while a re-acquisition run is in progress
            (or waited for) and no reference is usable; ``missing`` while nothing valid ever arrived.
        age_s: age of the reference at this tick [s], None without one.
        frame_number: the reference's frame number (None without one or if the source has none).
        acquired_frames: length of the current re-acquisition run (0 while tracking).
        dropped: cumulative count of rejected samples per reason (:data:`BODY_DROP_REASONS`).
        last_rejection: reason of the latest rejection, None once a later sample was accepted.
    """

    sample: PoseSample | None
    state: BodyState
    age_s: float | None
    frame_number: int | None
    acquired_frames: int
    dropped: Mapping[str, int]
    last_rejection: DropReason | None


class BodySampleGuard:
    """Validation, sign continuity, jump rejection, re-acquisition and freshness of body samples.

    Call :meth:`update` once per control tick. While a usable reference is at most ``zero_s`` old,
    each new sample must lie within :func:`jump_allowance` of it, else it is rejected and the
    reference kept (a lasting jump thus goes stale by age). At start, after the reference aged
    beyond ``zero_s`` and after :meth:`reset`, ``reacquire_frames`` consecutive valid samples, each
    within :func:`jump_allowance` of the one before, are needed; the newest then becomes the reference.

    Args:
        safety: thresholds (quaternion tolerance, the jump rule, re-acquisition run).
        age_limits: the body source's age limits [s].
    """

    def __init__(self, safety: SafetyConfig, age_limits: AgeLimits) -> None:
        self._safety = safety
        self._limits = age_limits
        self._dropped: dict[str, int] = dict.fromkeys(BODY_DROP_REASONS, 0)
        self._dropped_view: Mapping[str, int] | None = None  # the counters' snapshot until the next drop
        self._last_rejection: DropReason | None = None
        self._last_seen: object = None
        self._last_key: object = None
        self._reference: PoseSample | None = None
        self._reference_usable = False
        self._hemisphere_xyzw: FloatArray | None = None  # survives reset: returned q never flips sign
        self._candidate: PoseSample | None = None
        self._run_length = 0
        self._newest_time_s = -math.inf
        self._ever_valid = False
        self._last_valid_time_s = -math.inf  # receive stamp of the newest valid sample [s]

    def reset(self) -> None:
        """Forget the reference: the next use needs a new acquisition run (after tracking loss)."""
        self._reference_usable = False
        self._candidate = None
        self._run_length = 0

    def update(self, sample: PoseSample | None, now_s: float, source_healthy: bool = True) -> BodyGuardResult:
        """Process ``sample`` if it is new and return the verdict at ``now_s`` [s]. Never raises.

        With ``source_healthy`` false (the adapter reports a problem) a new sample is consumed
        unused: it never becomes new again, so the reference ages as if the source were silent.
        """
        try:
            now = float(now_s)
            if sample is not None and math.isfinite(now) and self._is_new(sample) and source_healthy:
                self._process(sample, now)
            return self._result(now)
        except Exception:  # defensive: whatever went wrong, the loop gets "not usable", not a raise
            self._reject(DropReason.INVALID)
            self.reset()
            return BodyGuardResult(None, "lost", None, None, 0, self._dropped_snapshot(), DropReason.INVALID)

    # -- per sample ---------------------------------------------------------------------------

    def _is_new(self, sample: object) -> bool:
        if sample is self._last_seen:
            return False
        try:
            key = (
                _key_part(getattr(sample, "receive_time_s", None)),
                _key_part(getattr(sample, "frame_number", None)),
            )
        except Exception:
            key = ("id", id(sample))
        self._last_seen = sample
        if key == self._last_key:
            return False
        self._last_key = key
        return True

    def _process(self, sample: object, now_s: float) -> None:
        try:
            candidate = self._validated(sample, now_s)
        except SampleRejected as rejected:
            self._reject(rejected.reason)
            return
        except Exception:  # a sample of the wrong shape, a property that raises, ...
            self._reject(DropReason.INVALID)
            return
        if candidate.receive_time_s < self._newest_time_s:
            self._reject(DropReason.OUT_OF_ORDER)  # never act on a backlog
            return
        self._ever_valid = True
        # The time that widens the jump allowance counts from the last valid frame *received*, not
        # from the held reference: a lasting swap is rejected frame after frame (and goes stale),
        # it is not let in once enough time has passed since the reference.
        previous_time_s = self._last_valid_time_s
        self._last_valid_time_s = max(previous_time_s, candidate.receive_time_s)
        reference = self._reference
        if reference is not None and self._tracking(now_s):
            if self._within_jump(reference, candidate, candidate.receive_time_s - previous_time_s):
                self._accept(candidate)
            else:
                self._reject(DropReason.JUMP)
            return
        self._acquire(candidate, now_s)

    def _validated(self, sample: object, now_s: float) -> PoseSample:
        # The checks' order decides which reason a sample with several faults is counted under.
        # Norms as numpy's own (sqrt of the vector's dot with itself, one correctly rounded sqrt
        # either way), so that they match np.linalg.norm to the bit; the rest on Python floats. No
        # np.errstate (it costs more than the checks): no numpy operation here can warn, the dots
        # and the division run only on values already bounded (|p| <= 1000 m, |q_i| <= 2, |q| ~ 1).
        position, position_floats = real_vector_and_floats(getattr(sample, "position_in_world"), 3)  # noqa: B009
        quat, quat_floats = real_vector_and_floats(getattr(sample, "quat_xyzw"), 4)  # noqa: B009
        receive_time_s = real_number(getattr(sample, "receive_time_s"))  # noqa: B009
        device = getattr(sample, "device_time_s", None)
        device_time_s = None if device is None else real_number(device)
        frame = getattr(sample, "frame_number", None)
        if (
            frame is not None
            and type(frame) is not int
            and (isinstance(frame, bool | np.bool_) or not isinstance(frame, numbers.Integral))
        ):
            raise SampleRejected(DropReason.INVALID)
        frame_number = None if frame is None else int(frame)
        if receive_time_s > now_s + FUTURE_TOLERANCE_S:
            raise SampleRejected(DropReason.FUTURE_STAMP)
        for value in position_floats:
            if not abs(value) <= POSITION_LIMIT_M:
                raise SampleRejected(DropReason.OUT_OF_RANGE)
        if norm(position) > POSITION_LIMIT_M:
            raise SampleRejected(DropReason.OUT_OF_RANGE)
        for value in quat_floats:
            if not abs(value) <= _QUAT_COEFFICIENT_LIMIT:
                raise SampleRejected(DropReason.QUAT_NORM)
        quat_norm = norm(quat)
        if not abs(quat_norm - 1.0) <= self._safety.quat_norm_tolerance:
            raise SampleRejected(DropReason.QUAT_NORM)
        return PoseSample(frozen(position), quat / quat_norm, receive_time_s, device_time_s, frame_number)

    def _tracking(self, now_s: float) -> bool:
        if self._reference is None or not self._reference_usable:
            return False
        if not now_s - self._reference.receive_time_s <= self._limits.zero_s:  # NaN: not tracking
            self._reference_usable = False  # stays lost even if a later tick's time went backwards
            return False
        return True

    def _within_jump(self, previous: PoseSample, new: PoseSample, elapsed_s: float) -> bool:
        allowed_m, allowed_deg = jump_allowance(self._safety, elapsed_s)
        offset = new.position_in_world - previous.position_in_world
        distance_m = norm(offset)
        cos_half = min(abs(float(new.quat_xyzw.dot(previous.quat_xyzw))), 1.0)  # q and -q alike
        angle_deg = math.degrees(2.0 * math.acos(cos_half))
        return distance_m <= allowed_m and angle_deg <= allowed_deg

    def _acquire(self, candidate: PoseSample, now_s: float) -> None:
        previous = self._candidate
        consistent = (
            previous is not None
            and now_s - previous.receive_time_s <= self._limits.zero_s
            and self._within_jump(previous, candidate, candidate.receive_time_s - previous.receive_time_s)
        )
        # An inconsistent frame may be the true pose after a swap: the run restarts from it.
        self._run_length = self._run_length + 1 if consistent else 1
        self._candidate = candidate
        self._newest_time_s = candidate.receive_time_s
        if self._run_length >= self._safety.reacquire_frames:
            self._accept(candidate)

    def _accept(self, sample: PoseSample) -> None:
        quat = sample.quat_xyzw
        if self._hemisphere_xyzw is not None and float(quat.dot(self._hemisphere_xyzw)) < 0.0:
            quat = -quat  # same rotation; keeps the orientation signal free of a sign spike
        quat = frozen(np.array(quat, dtype=np.float64))
        self._reference = PoseSample(
            sample.position_in_world, quat, sample.receive_time_s, sample.device_time_s, sample.frame_number
        )
        self._reference_usable = True
        self._hemisphere_xyzw = quat
        self._newest_time_s = sample.receive_time_s
        self._candidate = None
        self._run_length = 0
        self._last_rejection = None

    def _reject(self, reason: DropReason) -> None:
        self._dropped[reason] = self._dropped.get(reason, 0) + 1
        self._dropped_view = None
        self._last_rejection = reason
        # "Consecutive" valid frames: any rejection breaks a re-acquisition run.
        self._candidate = None
        self._run_length = 0

    # -- per tick -----------------------------------------------------------------------------

    def _dropped_snapshot(self) -> Mapping[str, int]:
        # One read-only copy per change of the counters, not per tick: a tick's result may be kept,
        # and a copy taken when nothing was dropped since is the same copy.
        view = self._dropped_view
        if view is None:
            view = self._dropped_view = MappingProxyType(dict(self._dropped))
        return view

    def _result(self, now_s: float) -> BodyGuardResult:
        reference = self._reference
        age_s = None if reference is None else now_s - reference.receive_time_s
        frame_number = None if reference is None else reference.frame_number
        state: BodyState
        usable = None
        if reference is not None and age_s is not None and self._tracking(now_s):
            state = freshness(age_s, self._limits)
            usable = reference
        elif self._run_length > 0:
            state = "acquiring"
        elif reference is not None and age_s is not None:
            stale = freshness(age_s, self._limits)
            state = "lost" if stale == "lost" else "zero"  # unusable (reset) even if recent
        else:
            state = "acquiring" if self._ever_valid else "missing"
        return BodyGuardResult(
            usable,
            state,
            age_s,
            frame_number,
            self._run_length,
            self._dropped_snapshot(),
            self._last_rejection,
        )
