"""The root of every error the project raises on purpose, and the evidence it carries.

Catching :class:`BodylinkError` catches a bad configuration, an adapter that cannot start or failed, a
Zenoh session that cannot open, an undecodable message, a recording that cannot be written or replayed,
and a session manifest that cannot be read; anything else is a bug. Each error keeps what was seen in
``evidence`` (a file and key, an adapter's kind, a path, the problems found), so a caller, a log line
or a test can use it without parsing the message.
"""

from __future__ import annotations

from collections.abc import Mapping


class BodylinkError(Exception):
    """An error the project raises on purpose.

    Args:
        message: what went wrong, for a person.
        evidence: what was seen, by name (``source``, ``key``, ``value``, ``adapter``, ``path``, ...).
    """

    def __init__(self, message: str = "", /, **evidence: object) -> None:
        super().__init__(message)
        self.evidence: Mapping[str, object] = evidence
