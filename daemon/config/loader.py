"""Load a YAML config into :class:`~daemon.config.models.Config`, or fail with a precise message.

Every error names the file, the key path, the value found and what is allowed, for example::

    config.yaml: control.gain_per_s = -1: must be greater than 0

Duplicate keys are errors too (PyYAML would silently keep the last one).
"""

from __future__ import annotations

import json
import typing
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ValidationError

from daemon.config.calibration import expand_calibrations
from daemon.config.models import Config
from daemon.config.range_file import expand_range_fit
from daemon.config.strict_yaml import ConfigError as ConfigError
from daemon.config.strict_yaml import read_yaml


def _fields_at(path: tuple[str | int, ...]) -> tuple[tuple[str | int, ...], list[str] | None]:
    """Walk the model classes along a pydantic error location.

    Returns the location without the discriminator tags pydantic inserts for tagged unions, and the
    field names allowed at the end of the path (None when the path does not end in a model).
    """
    clean, model = _walk(path)
    return clean, (sorted(model.model_fields) if model is not None else None)


def _walk(path: tuple[str | int, ...]) -> tuple[tuple[str | int, ...], type[BaseModel] | None]:
    """The location without union tags, and the model class it ends in (None if not a model)."""
    model: type[BaseModel] | None = Config
    clean: list[str | int] = []
    pending_union: list[type[BaseModel]] = []
    for part in path:
        if pending_union and isinstance(part, str):
            tagged = [m for m in pending_union if _kind_of(m) == part]
            pending_union = []
            if tagged:
                model = tagged[0]
                continue
        if isinstance(part, int) and model is not None:
            clean.append(part)  # an item of a list of models (keep_out_boxes_in_world.0): still that model
            continue
        if model is None or not isinstance(part, str) or part not in model.model_fields:
            clean.append(part)
            model = None
            continue
        clean.append(part)
        annotation = model.model_fields[part].annotation
        models = _models_in(annotation)
        model = models[0] if len(models) == 1 else None
        pending_union = models if len(models) > 1 else []
        if len(models) == 1 and _kind_of(models[0]) is not None:
            pending_union = models
    return tuple(clean), model


def _kinds_at(loc: tuple[str | int, ...]) -> list[str]:
    """The adapter kinds allowed for the tagged-union field at ``loc``."""
    model: type[BaseModel] = Config
    for part in loc[:-1]:
        fields = model.model_fields
        if not isinstance(part, str) or part not in fields:
            return []
        models = _models_in(fields[part].annotation)
        if len(models) != 1:
            return []
        model = models[0]
    field = model.model_fields.get(str(loc[-1])) if loc else None
    if field is None:
        return []
    return [kind for kind in (_kind_of(m) for m in _models_in(field.annotation)) if kind is not None]


def _models_in(annotation: Any) -> list[type[BaseModel]]:
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return [annotation]
    found: list[type[BaseModel]] = []
    for arg in typing.get_args(annotation):
        found.extend(_models_in(arg))
    return found


def _kind_of(model: type[BaseModel]) -> str | None:
    field = model.model_fields.get("kind")
    return None if field is None else str(field.default)


_BOUND_ERRORS = ("greater_than", "greater_than_equal", "less_than", "less_than_equal")


def _allowed_range(raw_loc: tuple[str | int, ...]) -> str | None:
    """``0 < value <= 0.5`` for the numeric field at ``raw_loc`` (from its bounds), or None."""
    _, model = _walk(raw_loc[:-1])
    if model is None:
        return None
    field = model.model_fields.get(str(raw_loc[-1]))
    if field is None:
        return None
    low = high = ""
    for bound in field.metadata:
        for name, symbol in (("gt", "<"), ("ge", "<=")):
            if getattr(bound, name, None) is not None:
                low = f"{getattr(bound, name)} {symbol} "
        for name, symbol in (("lt", "<"), ("le", "<=")):
            if getattr(bound, name, None) is not None:
                high = f" {symbol} {getattr(bound, name)}"
    return f"{low}value{high}" if low or high else None


def _describe(error: Any) -> str:
    loc, _ = _fields_at(tuple(error["loc"]))
    _, allowed = _fields_at(tuple(error["loc"][:-1]))
    key = ".".join(str(part) for part in loc) or "(top level)"
    value = error.get("input")
    message = (
        str(error["msg"])
        .replace("Input should be", "must be")
        .replace("Value error, ", "")
        .replace("must be an object", "must be a mapping of keys (a section)")
    )
    if error["type"] == "extra_forbidden":
        return f"{key}: unknown key (value {value!r}); allowed here: {', '.join(allowed or [])}"
    if error["type"] == "missing":
        return f"{key}: missing; {message}"
    if error["type"] in ("union_tag_invalid", "union_tag_not_found"):
        return f"{key}: {message}; kind must be one of {', '.join(repr(k) for k in _kinds_at(loc))}"
    if error["type"] in _BOUND_ERRORS:
        allowed_range = _allowed_range(tuple(error["loc"]))
        if allowed_range is not None:
            message = f"{message} (allowed: {allowed_range})"
    if isinstance(value, dict):
        # A check across several keys of a section: the message names them; the section's whole
        # content would only bury it.
        return f"{key}: {message}"
    return f"{key} = {value!r}: {message}"


def parse_config(data: Any, source: str = "<config>") -> Config:
    """Validate an already-parsed mapping; raise :class:`ConfigError` naming ``source``."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(source, [f"(top level) = {data!r}: must be a mapping of sections"])
    try:
        # Strict JSON validation: "yes" is not a bool, "200" is not a number, true is not 0.02. The
        # round trip through JSON keeps YAML lists valid for tuple fields (strict Python mode would not).
        return Config.model_validate_json(json.dumps(data, default=str), strict=True)
    except ValidationError as error:
        raise ConfigError(source, [_describe(e) for e in error.errors()]) from None


def _resolve_files(config: Config, folder: Path) -> Config:
    """File paths in the config that are relative are relative to the config file's folder (not to
    wherever the daemon was started: systemd starts it in /)."""

    def resolved(value: str | None) -> str | None:
        if value is None or Path(value).is_absolute():
            return value
        return str((folder / value).resolve())

    security = config.zenoh.security
    tls = security.tls
    if tls is not None:
        tls = tls.model_copy(
            update={
                "root_ca_certificate": resolved(tls.root_ca_certificate),
                "certificate": resolved(tls.certificate),
                "private_key": resolved(tls.private_key),
            }
        )
    security = security.model_copy(
        update={
            "password_file": resolved(security.password_file),
            "dictionary_file": resolved(security.dictionary_file),
            "tls": tls,
        }
    )
    return config.model_copy(
        update={
            "zenoh": config.zenoh.model_copy(update={"security": security}),
            "record": config.record.model_copy(update={"path": resolved(config.record.path)}),
        }
    )


def load_config(path: str | Path | None) -> Config:
    """Load and validate ``path``; ``None`` gives the built-in defaults (the loopback backend).

    Relative file paths inside (Zenoh secrets, TLS files, the recording, calibration files) are taken
    relative to the config file's folder. A registration given as ``{calibration: FILE}`` is that
    file's transform (:func:`daemon.config.calibration.expand_calibrations`), and ``control.range_fit:
    FILE`` sets the gains fitted to a participant's range (:func:`daemon.config.range_file.expand_range_fit`).
    """
    if path is None:
        return Config()
    source, folder = str(path), Path(path).parent
    data = expand_range_fit(expand_calibrations(read_yaml(path), folder, source), folder, source)
    return _resolve_files(parse_config(data, source), folder)
