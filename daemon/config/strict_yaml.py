"""The YAML every file of the daemon's configuration is read with, and the error that names the file.

A config and a calibration file are both read by :func:`read_yaml`: a safe loader that refuses
duplicate keys (PyYAML would silently keep the last one), and errors as :class:`ConfigError`, one
line per problem, each prefixed by the file.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from common.errors import BodylinkError


class ConfigError(BodylinkError):
    """A config that cannot be used; ``problems`` holds one line per problem."""

    def __init__(self, source: str, problems: list[str]) -> None:
        self.source = source
        self.problems = problems
        super().__init__(
            "\n".join(f"{source}: {problem}" for problem in problems), source=source, problems=problems
        )


class StrictLoader(yaml.SafeLoader):
    """A safe loader that refuses duplicate keys."""


def _construct_mapping(loader: StrictLoader, node: yaml.MappingNode) -> dict[Any, Any]:
    mapping: dict[Any, Any] = {}
    for key_node, value_node in node.value:
        key = loader.construct_object(key_node)
        if key in mapping:
            raise yaml.constructor.ConstructorError(None, None, f"duplicate key {key!r}", key_node.start_mark)
        mapping[key] = loader.construct_object(value_node, deep=True)
    return mapping


StrictLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping)


def read_yaml(path: str | Path) -> Any:
    """The parsed contents of a YAML (or JSON) file; :class:`ConfigError` naming the file when it
    cannot be read or parsed (with the line and column of a syntax error)."""
    source = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as error:
        raise ConfigError(source, [f"cannot read the file: {error.strerror or error}"]) from None
    try:
        return yaml.load(text, Loader=StrictLoader)
    except yaml.YAMLError as error:
        mark = getattr(error, "problem_mark", None) or getattr(error, "context_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
        problem = getattr(error, "problem", None) or str(error)
        raise ConfigError(source, [f"YAML syntax error at {where}{problem}"]) from None
