"""Who may command the robot: Zenoh's own authentication and access control on the daemon's session.

Off by default, because the default session listens on loopback only. Opening it to the headset's
network takes three parts of Zenoh itself (checked against eclipse-zenoh 1.10):

- user-password authentication (``transport/auth/usrpwd``): a peer that connects must prove a
  ``user:password`` pair of the dictionary file by an HMAC challenge, or Zenoh closes the link
  before any message flows. It is one-way: the side that accepts checks the side that opens.
- access control (``access_control``), default deny: per authenticated username, who may query
  ``<prefix>/cmd/**`` (arm, mode...), who only ``cmd/stop`` and ``cmd/disarm``, who may put
  ``<prefix>/headset/**`` or ``<prefix>/input/**``, who may subscribe to what the daemon publishes.
- optionally TLS (``transport/link/tls``): encryption, and with ``mutual`` a CA-signed client
  certificate before the password is even asked.

Secrets never sit in the YAML: the daemon's own password and the dictionary are files that only
their owner may read. The same section serves the processes that connect to the daemon (the
``bodylink`` CLI, a bridge, a headset stand-in) with ``role="client"``: they send their own
``user`` and password and use no dictionary and no access control.
"""

from __future__ import annotations

import json
import os
import stat
from typing import Any, Literal, NamedTuple

from daemon.config.zenoh_security import (
    USERNAME_PATTERN,
    ZenohAccessControlConfig,
    ZenohSecurityConfig,
    ZenohSecurityError,
    ZenohTlsConfig,
    check_exposure,
    is_loopback_endpoint,
)
from protocol.keys import Keys

__all__ = [
    "USERNAME_PATTERN",
    "SessionRole",
    "ZenohAccessControlConfig",
    "ZenohSecurityConfig",
    "ZenohSecurityError",
    "ZenohTlsConfig",
    "access_control_json",
    "apply_security",
    "check_exposure",
    "is_loopback_endpoint",
    "read_private_file",
    "security_entries",
]

SessionRole = Literal["daemon", "client"]


def read_private_file(path: str, key: str) -> str:
    """The text of a secret file that only its owner may read.

    Args:
        path: the file.
        key: the config key that names it, for the error message.

    Raises:
        ZenohSecurityError: the file is missing, unreadable, or readable by group or others.
    """
    try:
        mode = os.stat(path).st_mode
        if mode & (stat.S_IRWXG | stat.S_IRWXO):
            raise ZenohSecurityError(
                f"{key}: {path} is accessible by group or others (mode {stat.filemode(mode)}); "
                f"it holds a secret: chmod 600 {path}"
            )
        with open(path, encoding="utf-8") as file:
            return file.read()
    except OSError as error:
        raise ZenohSecurityError(f"{key}: cannot read {path}: {error.strerror}") from error


def read_password(path: str) -> str:
    """This process's own password: the file's text without its final line break."""
    key = "zenoh.security.password_file"
    text = read_private_file(path, key)
    password = text[:-2] if text.endswith("\r\n") else text.removesuffix("\n")
    if not password:
        raise ZenohSecurityError(f"{key}: {path} is empty")
    if "\n" in password or "\r" in password or password != password.strip():
        # Zenoh strips the dictionary's entries: such a password could never match one.
        raise ZenohSecurityError(f"{key}: {path} must hold one line without leading or trailing spaces")
    return password


def read_dictionary_users(path: str) -> set[str]:
    """The usernames of a usrpwd dictionary, checked line by line as Zenoh 1.10 parses it."""
    key = "zenoh.security.dictionary_file"
    users: set[str] = set()
    for number, line in enumerate(read_private_file(path, key).splitlines(), start=1):
        if not line.strip():
            continue  # Zenoh skips blank lines, and only those (no comments)
        user, sep, password = line.partition(":")
        if not sep or not user.strip() or not password.strip():
            raise ZenohSecurityError(f"{key}: {path} line {number} is not user:password (no comments)")
        users.add(user.strip())
    return users


class _Grant(NamedTuple):
    flow: Literal["ingress", "egress"]
    messages: tuple[str, ...]
    key_exprs: tuple[str, ...]


def _grants(prefix: str) -> dict[str, tuple[_Grant, _Grant]]:
    """Per role: what the peer may send in, and the daemon's declarations and answers it must receive.

    The egress half is not optional: a peer sends a query only toward a queryable declared to it,
    and a put only toward a subscriber declared to it (checked with Zenoh 1.10).
    """
    keys = Keys(prefix)
    everything, commands = (f"{prefix}/**",), (f"{prefix}/cmd/**",)
    stops = (keys.command("stop"), keys.command("disarm"))
    headset, inputs = (f"{prefix}/headset/**",), (f"{prefix}/input/**",)
    liveliness_watch = ("declare_liveliness_subscriber", "liveliness_query")
    answers = ("reply", "declare_queryable")
    return {
        "command": (_Grant("ingress", ("query",), commands), _Grant("egress", answers, commands)),
        "stop": (_Grant("ingress", ("query",), stops), _Grant("egress", answers, stops)),
        "pose": (
            _Grant("ingress", ("put", "liveliness_token"), headset),
            _Grant("egress", ("declare_subscriber", *liveliness_watch), headset),
        ),
        "inputs": (_Grant("ingress", ("put",), inputs), _Grant("egress", ("declare_subscriber",), inputs)),
        "observe": (
            _Grant("ingress", ("declare_subscriber", *liveliness_watch), everything),
            _Grant("egress", ("put", "delete", "liveliness_token"), everything),
        ),
    }


def access_control_json(access: ZenohAccessControlConfig, prefix: str = "bodylink") -> dict[str, Any]:
    """The json5 value of ``access_control``: default deny, one allow policy per role held by someone.

    Args:
        access: the ``zenoh.security.access_control`` section.
        prefix: the key prefix (``zenoh.prefix``) the rules cover.
    """
    holders: dict[str, tuple[str, ...] | None] = {
        "command": access.may_command,
        "stop": access.may_stop,
        "pose": access.may_publish_pose,
        "inputs": access.may_publish_inputs,
        "observe": access.may_observe,
    }
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for role, grants in _grants(prefix).items():
        usernames = holders[role]
        if usernames == ():
            continue  # no one holds the role (and Zenoh refuses an empty username list)
        role_id = f"{prefix}-{role}"
        for grant in grants:
            rules.append(
                {
                    "id": f"{role_id}-{grant.flow}",
                    "permission": "allow",
                    "flows": [grant.flow],
                    "messages": list(grant.messages),
                    "key_exprs": list(grant.key_exprs),
                }
            )
        # observe: null is a subject without properties, which Zenoh matches with every link (all
        # of them authenticated when the dictionary is set).
        subject: dict[str, Any] = {"id": role_id}
        if usernames is not None:
            subject["usernames"] = list(usernames)
        subjects.append(subject)
        rule_ids = [f"{role_id}-{grant.flow}" for grant in grants]
        policies.append({"id": role_id, "rules": rule_ids, "subjects": [role_id]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def security_entries(
    security: ZenohSecurityConfig, *, prefix: str = "bodylink", role: SessionRole = "daemon"
) -> dict[str, Any]:
    """The Zenoh config keys and values for ``security`` (secret files read and checked here).

    Args:
        security: the ``zenoh.security`` section.
        prefix: the key prefix (``zenoh.prefix``) the access control rules cover.
        role: ``daemon`` (accepts: dictionary, access control, TLS server side) or ``client`` (only
            connects: its own credentials, TLS client side).

    Raises:
        ZenohSecurityError: a secret file is unsafe or malformed, or a username is not in the dictionary.
    """
    entries: dict[str, Any] = {}
    if security.user is not None and security.password_file is not None:
        entries["transport/auth/usrpwd/user"] = security.user
        entries["transport/auth/usrpwd/password"] = read_password(security.password_file)
    if role == "daemon" and security.dictionary_file is not None:
        known = read_dictionary_users(security.dictionary_file)
        # The daemon's own user is how the CLI on this machine gets in; a listed name that is not
        # in the dictionary is a typo that would silently grant nothing.
        wanted: dict[str, tuple[str, ...]] = {"zenoh.security.user": (security.user or "",)}
        if security.access_control.enabled:
            for name, names in security.access_control.roles().items():
                wanted[f"zenoh.security.access_control.{name}"] = names
        for key, names in wanted.items():
            missing = sorted(name for name in names if name not in known)
            if missing:
                raise ZenohSecurityError(
                    f"{key}: {missing} not in zenoh.security.dictionary_file {security.dictionary_file}, "
                    "so could never authenticate"
                )
        entries["transport/auth/usrpwd/dictionary_file"] = security.dictionary_file
    if role == "daemon" and security.access_control.enabled:
        entries["access_control"] = access_control_json(security.access_control, prefix)
    tls = security.tls
    if tls is not None:
        entries["transport/link/tls/root_ca_certificate"] = tls.root_ca_certificate
        side = "listen" if role == "daemon" else "connect"
        if tls.certificate is not None and tls.private_key is not None:
            read_private_file(tls.private_key, "zenoh.security.tls.private_key")
            entries[f"transport/link/tls/{side}_certificate"] = tls.certificate
            entries[f"transport/link/tls/{side}_private_key"] = tls.private_key
        entries["transport/link/tls/enable_mtls"] = tls.mutual
    return entries


def apply_security(
    zc: Any, security: ZenohSecurityConfig, *, prefix: str = "bodylink", role: SessionRole = "daemon"
) -> None:
    """Insert the keys of :func:`security_entries` into the ``zenoh.Config`` ``zc``.

    Raises:
        ZenohSecurityError: as :func:`security_entries`, or Zenoh refused a key (the key is named).
    """
    for key, value in security_entries(security, prefix=prefix, role=role).items():
        try:
            zc.insert_json5(key, json.dumps(value))
        except Exception as error:  # zenoh.ZError, whose text may quote the value
            reason, shown = str(error), json.dumps(value)[:200]
            if key.endswith("/password"):
                reason, shown = reason.replace(str(value), "<password>"), "<password>"
            raise ZenohSecurityError(f"zenoh refused {key} = {shown}: {reason}") from None
