"""What every message bodylink accepts from a peer shares: limits, one strict base model, the
drop-reason vocabulary, and the bounded JSON decoder.

Strict, for every inbound message (:class:`InboundMessage`): a peer's JSON is taken at its word.
``"1.0"`` is not a number, ``true`` is not 1 and 1 is not ``true``, an unknown key is an error, and
NaN or Infinity is an error. A JSON integer is a valid float (``1`` for ``1.0``): JSON does not tell
them apart, and serializers write either.

One leniency, for Unity's ``JsonUtility`` (which cannot write null and writes every public field,
``""`` for a string it never set): an *optional* string field given ``""`` means "not given", as
if it were null (:data:`EmptyIsNone`). A required string never gets it: ``""`` is not a frame name.

A refused payload raises the codec's error, a :class:`CodecError` whose ``reason`` is one short
machine word (:class:`DropReason`, with the field when there is one: ``wrong_type:quat_xyzw``,
``unknown_field:foo``, ``invalid_json``, ``oversized``). Adapters count it, log it and report it
as their ``last_drop_reason``.

Imports only pydantic and the standard library, like the rest of ``protocol/``.
"""

from __future__ import annotations

import math
import types
from collections.abc import Sequence
from typing import Annotated, Any, Literal, TypeVar, Union, get_args, get_origin

from pydantic import BaseModel, BeforeValidator, ConfigDict, ValidationError
from pydantic_core import ErrorDetails, PydanticCustomError

from common.errors import BodylinkError
from common.reasons import DropReason
from common.rotations import QUAT_NORM_LIMIT

MAX_PAYLOAD_BYTES = 64 * 1024
"""Larger payloads are rejected before parsing: a pose or sample message is about 200 bytes."""
QUAT_NORM_TOLERANCE = QUAT_NORM_LIMIT
"""A quaternion whose norm is further than this from 1 is not a rotation: the message is dropped
(``not_unit``). Nearer, the body guard judges it by the configured tolerance (``common.rotations``)."""
POSITION_LIMIT_M = 1000.0
"""Largest accepted coordinate [m]: no tracked body or headset in a lab is further from the origin."""

M = TypeVar("M", bound=BaseModel)
E = TypeVar("E", bound=ValueError)
T = TypeVar("T")


# -- why a payload was dropped ----------------------------------------------------------------------


# The first word of a drop reason is a :class:`common.reasons.DropReason` (the daemon's one vocabulary
# of them); a field follows after ``:`` when the error has one.


_KIND_OF_ERROR: dict[str, DropReason] = {
    "json_invalid": DropReason.INVALID_JSON,
    "recursion_loop": DropReason.INVALID_JSON,
    "missing": DropReason.MISSING_FIELD,
    "extra_forbidden": DropReason.UNKNOWN_FIELD,
    "finite_number": DropReason.NON_FINITE,
    "too_short": DropReason.WRONG_LENGTH,
    "too_long": DropReason.WRONG_LENGTH,
    "string_too_short": DropReason.WRONG_LENGTH,
    "string_too_long": DropReason.WRONG_LENGTH,
    "greater_than": DropReason.OUT_OF_RANGE,
    "greater_than_equal": DropReason.OUT_OF_RANGE,
    "less_than": DropReason.OUT_OF_RANGE,
    "less_than_equal": DropReason.OUT_OF_RANGE,
    "int_from_float": DropReason.WRONG_TYPE,
    "none_required": DropReason.WRONG_TYPE,
    DropReason.OUT_OF_RANGE.value: DropReason.OUT_OF_RANGE,  # raised by check_pose_geometry & co.
    DropReason.NOT_UNIT.value: DropReason.NOT_UNIT,
}
_LOCATION_MAX_CHARS = 48


def _kind(error: ErrorDetails) -> DropReason:
    error_type = error["type"]
    if error_type == "missing" and error["loc"] and isinstance(error["loc"][-1], int):
        return DropReason.WRONG_LENGTH  # an array item missing: the array is too short
    kind = _KIND_OF_ERROR.get(error_type)
    if kind is not None:
        return kind
    if error_type.endswith(("_type", "_parsing")):  # float_type, tuple_type, model_type, bool_parsing...
        return DropReason.WRONG_TYPE
    return DropReason.BAD_VALUE  # literal_error, string_pattern_mismatch, value_error, ...


def _location(error: ErrorDetails) -> str:
    # Field names only (an array index says little); a model-level check names its field in ctx.
    # The sender chose an unknown key: keep it a short word, never text that could break a log line.
    parts = [part for part in error["loc"] if isinstance(part, str)]
    if not parts and "ctx" in error and isinstance(error["ctx"].get("field"), str):
        parts = [error["ctx"]["field"]]
    text = ".".join(parts)[:_LOCATION_MAX_CHARS]
    return "".join(c if c.isascii() and (c.isalnum() or c in "_.") else "_" for c in text)


def drop_reason(errors: Sequence[ErrorDetails]) -> str:
    """The drop reason of a validation failure (its ``errors()``): the first error's kind and field,
    ``kind:field``."""
    if not errors:
        return DropReason.BAD_VALUE.value
    first = errors[0]
    location = _location(first)
    kind = _kind(first).value
    return f"{kind}:{location}" if location else kind


def _describe(errors: Sequence[ErrorDetails], shown: int = 3) -> str:
    # For a person reading the log: where, what, and what came instead, a few errors at most.
    parts = []
    for error in errors[:shown]:
        where = ".".join(str(part) for part in error["loc"]) or "message"
        got = repr(error.get("input"))
        got = got if len(got) <= 40 else got[:37] + "..."
        parts.append(f"{where}: {error['msg']} [{error['type']}] (got {got})")
    more = f"; and {len(errors) - shown} more" if len(errors) > shown else ""
    return "; ".join(parts) + more


class CodecError(BodylinkError, ValueError):
    """A payload a decoder refused.

    Attributes:
        reason: why, as a drop reason (``wrong_type:position``, ``invalid_json``, ``oversized``).
    """

    reason: str = DropReason.BAD_VALUE.value


def _rejected(error: type[E], message: str, reason: str) -> E:
    rejected = error(message)
    if isinstance(rejected, CodecError):  # a plain ValueError subclass carries only its text
        rejected.reason = reason
    return rejected


# -- the strict base of every inbound message -------------------------------------------------------


def _empty_is_none(value: object) -> object:
    return None if isinstance(value, str) and value == "" else value


def _exact_int(value: object) -> object:
    # A Literal of ints compares by value: without this, true and 1.0 would pass as 1.
    if isinstance(value, bool) or not isinstance(value, int):
        raise PydanticCustomError("int_type", "Input should be a valid integer")
    return value


EMPTY_IS_NONE = BeforeValidator(_empty_is_none)
"""``""`` is "not given" (None): for optional string fields only, and last in their metadata, so
the string's own constraints (length, pattern) still apply to every other string."""
EXACT_INT = BeforeValidator(_exact_int)
"""Only a JSON integer may match an integer ``Literal`` (``schema_version``), not ``true`` or ``1.0``."""

EmptyIsNone = Annotated[T | None, EMPTY_IS_NONE]
"""An optional string (or string ``Literal``) field of an inbound message: ``""`` reads as None."""
ExactInt = Annotated[T, EXACT_INT]
"""An integer ``Literal`` field of an inbound message (``ExactInt[Literal[1]]``)."""


def _is_union(annotation: object) -> bool:
    return get_origin(annotation) in (Union, types.UnionType)


def _is_text(annotation: object) -> bool:
    if annotation is str:
        return True
    return get_origin(annotation) is Literal and all(isinstance(value, str) for value in get_args(annotation))


def _is_optional_text(annotation: object) -> bool:
    if not _is_union(annotation):
        return False
    members = get_args(annotation)
    return type(None) in members and all(_is_text(m) for m in members if m is not type(None))


def _has_int_literal(annotation: object) -> bool:
    members = get_args(annotation) if _is_union(annotation) else (annotation,)
    return any(
        get_origin(member) is Literal and any(type(value) is int for value in get_args(member))
        for member in members
    )


class InboundMessage(BaseModel):
    """The base of every message bodylink accepts from a peer (headset pose, bridged samples,
    command requests): strict types, no unknown keys, no NaN or Infinity, frozen.

    Two things strict mode leaves open are closed field by field, and a subclass that forgets
    either fails at import: an optional string must be :data:`EmptyIsNone` (Unity's ``""``), an
    integer ``Literal`` must be :data:`ExactInt` (``true`` is not 1).
    """

    model_config = ConfigDict(strict=True, extra="forbid", frozen=True, allow_inf_nan=False)

    @classmethod
    def __pydantic_init_subclass__(cls, **kwargs: Any) -> None:
        super().__pydantic_init_subclass__(**kwargs)
        for name, field in cls.model_fields.items():
            if _is_optional_text(field.annotation) and field.metadata[-1:] != [EMPTY_IS_NONE]:
                raise TypeError(
                    f"{cls.__name__}.{name}: an optional string of an inbound message is EmptyIsNone[...] "
                    '(with EMPTY_IS_NONE last): Unity writes "" for a string it never set'
                )
            if _has_int_literal(field.annotation) and EXACT_INT not in field.metadata:
                raise TypeError(
                    f"{cls.__name__}.{name}: an integer Literal of an inbound message is ExactInt[...]: "
                    "a Literal alone takes true and 1.0 for 1"
                )


# -- checks and the decoder -------------------------------------------------------------------------


def check_pose_geometry(field: str, position: Sequence[float], quat_xyzw: Sequence[float]) -> None:
    """Raise a ``ValueError`` (pydantic's ``out_of_range`` / ``not_unit`` errors, naming the field)
    for a coordinate beyond ``POSITION_LIMIT_M`` or a quaternion norm further than
    ``QUAT_NORM_TOLERANCE`` from 1 (for use in a model validator)."""
    if any(abs(value) > POSITION_LIMIT_M for value in position):
        raise PydanticCustomError(
            DropReason.OUT_OF_RANGE.value,
            "{field} {position} is beyond {limit_m} m",
            {"field": field, "position": list(position), "limit_m": POSITION_LIMIT_M},
        )
    norm = math.sqrt(sum(value * value for value in quat_xyzw))
    if abs(norm - 1.0) > QUAT_NORM_TOLERANCE:
        raise PydanticCustomError(
            DropReason.NOT_UNIT.value,
            "quat_xyzw norm {norm} is not within {tolerance} of 1",
            {"field": "quat_xyzw", "norm": round(norm, 4), "tolerance": QUAT_NORM_TOLERANCE},
        )


def decode_bounded(
    model: type[M], payload: bytes | bytearray | memoryview | str, error: type[ValueError], what: str
) -> M:
    """Parse and validate ``payload`` as ``model``; every failure raises ``error`` and nothing else.

    Args:
        model: the message model.
        payload: the JSON text, bytes or str, at most ``MAX_PAYLOAD_BYTES``.
        error: the codec's own error type (a :class:`CodecError` also gets the drop ``reason``).
        what: the message's name in error texts (``"head pose"``).
    """
    size = len(payload.encode()) if isinstance(payload, str) else len(payload)
    if size > MAX_PAYLOAD_BYTES:
        raise _rejected(error, f"payload of {size} bytes exceeds {MAX_PAYLOAD_BYTES}", DropReason.OVERSIZED)
    try:
        data = payload if isinstance(payload, str) else bytes(payload)
        return model.model_validate_json(data)
    except ValidationError as invalid:
        errors = invalid.errors(include_url=False)  # once: this runs for every bad message
        reason = drop_reason(errors)
        message = f"invalid {what}: {_describe(errors)}"
        raise _rejected(error, message, reason) from invalid
    except (ValueError, TypeError, RecursionError) as undecodable:  # defensive: one error type
        raise _rejected(error, f"undecodable {what}: {undecodable}", DropReason.INVALID_JSON) from undecodable
