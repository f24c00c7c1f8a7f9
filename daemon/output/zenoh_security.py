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

import ipaddress
import json
import os
import re
import stat
from collections.abc import Sequence
from typing import Any, Literal, NamedTuple

from pydantic import Field, model_validator

from adapters.config_base import StrictModel
from protocol.keys import Keys

SessionRole = Literal["daemon", "client"]
USERNAME_PATTERN = r"^[A-Za-z0-9_.@\-]+$"  # no ':' (the dictionary's separator), no whitespace


class ZenohSecurityError(ValueError):
    """The security section cannot be applied (a secret file is unsafe or malformed, a key refused)."""


class ZenohAccessControlConfig(StrictModel):
    """Zenoh access control, default deny: each list names the usernames (of the dictionary) allowed."""

    enabled: bool = Field(False, description="filter every message of every remote peer (default deny)")
    may_command: tuple[str, ...] = Field(
        (), description="may query <prefix>/cmd/** (arm, disarm, stop, reattach, mode)"
    )
    may_stop: tuple[str, ...] = Field((), description="may query <prefix>/cmd/stop and cmd/disarm only")
    may_publish_pose: tuple[str, ...] = Field((), description="may put <prefix>/headset/** (pose, alive)")
    may_publish_inputs: tuple[str, ...] = Field((), description="may put <prefix>/input/** (input bridges)")
    may_observe: tuple[str, ...] | None = Field(
        None, description="may subscribe to <prefix>/** (the state); null: every authenticated peer"
    )

    @model_validator(mode="after")
    def _usernames_are_names(self) -> ZenohAccessControlConfig:
        for role, names in self.roles().items():
            for name in names:
                if not re.fullmatch(USERNAME_PATTERN, name):
                    raise ValueError(f"access_control.{role}: {name!r} is not a username like headset-1")
        if self.may_observe == ():
            raise ValueError("access_control.may_observe: an empty list; use null for every peer")
        return self

    def roles(self) -> dict[str, tuple[str, ...]]:
        """The username lists by key name (``may_observe`` only when it is a list)."""
        roles = {
            "may_command": self.may_command,
            "may_stop": self.may_stop,
            "may_publish_pose": self.may_publish_pose,
            "may_publish_inputs": self.may_publish_inputs,
        }
        if self.may_observe is not None:
            roles["may_observe"] = self.may_observe
        return roles


class ZenohTlsConfig(StrictModel):
    """TLS for ``tls/`` (and ``quic/``) endpoints; paths to PEM files."""

    root_ca_certificate: str = Field(description="CA that signed the other side's certificate")
    certificate: str | None = Field(
        None, description="this side's certificate (the daemon's when it listens, a client's when mutual)"
    )
    private_key: str | None = Field(None, description="its private key (a file only its owner may read)")
    mutual: bool = Field(False, description="mTLS: a client must present a certificate signed by the CA")

    @model_validator(mode="after")
    def _certificate_with_key(self) -> ZenohTlsConfig:
        if (self.certificate is None) != (self.private_key is None):
            raise ValueError("tls.certificate and tls.private_key go together")
        if self.mutual and self.certificate is None:
            raise ValueError("tls.mutual needs this side's certificate and private_key")
        return self


class ZenohSecurityConfig(StrictModel):
    """Authentication and access control of the Zenoh session (all off: loopback use only)."""

    user: str | None = Field(None, pattern=USERNAME_PATTERN, description="this process's own username")
    password_file: str | None = Field(
        None, description="file holding this process's own password (mode 600; never inline in the YAML)"
    )
    dictionary_file: str | None = Field(
        None, description="daemon: the peers allowed to connect, one user:password a line (mode 600)"
    )
    access_control: ZenohAccessControlConfig = Field(default_factory=ZenohAccessControlConfig)
    tls: ZenohTlsConfig | None = None
    allow_unauthenticated_network: bool = Field(
        False, description="accept listening beyond loopback without auth and access control (never on a lab)"
    )

    @model_validator(mode="after")
    def _consistent(self) -> ZenohSecurityConfig:
        if (self.user is None) != (self.password_file is None):
            raise ValueError("security.user and security.password_file go together")
        if self.dictionary_file is not None and self.user is None:
            raise ValueError(
                "security.dictionary_file needs the daemon's own user and password_file: the bodylink "
                "CLI and bridges reading this config authenticate with them"
            )
        if self.access_control.enabled and self.dictionary_file is None:
            raise ValueError(
                "security.access_control names usernames, which only user-password authentication "
                "establishes: set security.dictionary_file"
            )
        return self

    @property
    def authenticates(self) -> bool:
        """Whether a listening session asks every peer for a password of the dictionary."""
        return self.dictionary_file is not None


def is_loopback_endpoint(endpoint: str) -> bool:
    """Whether ``endpoint`` (``tcp/127.0.0.1:7447``...) can be reached only from this machine."""
    protocol, _, address = endpoint.partition("/")
    if protocol.startswith("unix"):
        return True  # a file on this machine
    host = address.split("#", 1)[0].split("?", 1)[0].rsplit(":", 1)[0].strip("[]")
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a host name: it may resolve to anything


def check_exposure(
    listen_endpoints: Sequence[str], security: ZenohSecurityConfig, connect_endpoints: Sequence[str] = ()
) -> list[str]:
    """Problems of a session's endpoints under ``security`` (empty: consistent).

    Args:
        listen_endpoints: the ``zenoh.listen`` endpoints, for example ``tcp/192.168.1.30:7447``.
        security: the ``zenoh.security`` section.
        connect_endpoints: the ``zenoh.connect`` endpoints.

    Returns:
        One sentence per problem, naming the keys to change.
    """
    problems: list[str] = []
    exposed = [endpoint for endpoint in listen_endpoints if not is_loopback_endpoint(endpoint)]
    if exposed and not security.allow_unauthenticated_network:
        if not security.authenticates:
            problems.append(
                f"zenoh.listen {exposed} reaches beyond this machine: set zenoh.security.dictionary_file "
                "(user-password authentication), or allow_unauthenticated_network: true"
            )
        if not security.access_control.enabled:
            problems.append(
                f"zenoh.listen {exposed} reaches beyond this machine: set zenoh.security.access_control."
                "enabled: true with the usernames that may command, or allow_unauthenticated_network: true"
            )
    if listen_endpoints and security.user is not None and not security.authenticates:
        problems.append(
            "zenoh.security.user without a dictionary_file turns authentication on for zenoh.listen with no "
            "one allowed: every peer would be refused (a process that only connects: listen: [])"
        )
    # Only a listening session (the daemon role) applies access control; a client only presents the
    # credentials, so the daemon's own section may be reused by the CLI and bridges (listen: []).
    if connect_endpoints and listen_endpoints and security.access_control.enabled:
        problems.append(
            "zenoh.connect with access control: a link the daemon opens carries no peer username, so "
            "default deny would drop all its traffic; let peers connect to zenoh.listen instead"
        )
    secure = [e for e in listen_endpoints if e.startswith(("tls/", "quic/"))]
    if secure and (security.tls is None or security.tls.certificate is None):
        problems.append(f"zenoh.listen {secure} needs zenoh.security.tls with certificate and private_key")
    if any(e.startswith(("tls/", "quic/")) for e in connect_endpoints) and security.tls is None:
        problems.append("zenoh.connect to tls/ or quic/ needs zenoh.security.tls.root_ca_certificate")
    return problems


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
