"""The ``zenoh.security`` section: who may connect to the daemon's Zenoh session and what they may do.

The models and the exposure rule only: listening anywhere but loopback needs user-password
authentication and access control. Applying them to a session (reading the secret files, building
Zenoh's access-control rules) is :mod:`daemon.report.zenoh_security`. Imports only pydantic.
"""

from __future__ import annotations

import ipaddress
import re
from collections.abc import Sequence

from pydantic import Field, model_validator

from common.config_base import StrictModel
from common.errors import BodylinkError

USERNAME_PATTERN = r"^[A-Za-z0-9_.@\-]+$"  # no ':' (the dictionary's separator), no whitespace


class ZenohSecurityError(BodylinkError, ValueError):
    """The security section cannot be applied (a secret file is unsafe or malformed, a key refused)."""


class ZenohAccessControlConfig(StrictModel):
    """Zenoh access control, default deny: each list names the usernames (of the dictionary) allowed."""

    enabled: bool = Field(False, description="filter every message of every remote peer (default deny)")
    may_command: tuple[str, ...] = Field(
        (), description="may query <prefix>/cmd/** (arm, disarm, stop, reattach, mode, attach, detach)"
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
