"""Opening the daemon's Zenoh session from the validated config.

Hermetic by default: peer mode, multicast and gossip scouting off, explicit endpoints. Nothing
outside the machine is reached unless the config names it.
"""

from __future__ import annotations

import json
from typing import Any

from common.errors import BodylinkError
from daemon.config.models import ZenohConfig
from daemon.report.zenoh_security import SessionRole, apply_security


class ZenohError(BodylinkError, RuntimeError):
    """The Zenoh session could not be opened (for example: the listen port is taken)."""


def zenoh_config(config: ZenohConfig, role: SessionRole | None = None) -> Any:
    """A ``zenoh.Config`` for ``config``, with its authentication and access control.

    A session that listens accepts peers (the daemon role: the dictionary of who may connect and the
    access control); one that only connects is a client (it presents the credentials).
    """
    import zenoh

    zc = zenoh.Config()
    zc.insert_json5("mode", json.dumps(config.mode))
    zc.insert_json5("scouting/multicast/enabled", json.dumps(config.multicast_scouting))
    zc.insert_json5("scouting/gossip/enabled", "false")
    zc.insert_json5("listen/endpoints", json.dumps(list(config.listen)))
    zc.insert_json5("connect/endpoints", json.dumps(list(config.connect)))
    role = role or ("daemon" if config.listen else "client")
    apply_security(zc, config.security, prefix=config.prefix, role=role)
    return zc


def open_session(config: ZenohConfig) -> Any:
    """Open a session; raise :class:`ZenohError` with the endpoints named when it fails."""
    import zenoh

    try:
        return zenoh.open(zenoh_config(config))
    except Exception as error:  # zenoh raises its own ZError for every failure
        raise ZenohError(
            f"cannot open the Zenoh session (mode {config.mode}, listen {list(config.listen)}, "
            f"connect {list(config.connect)}): {error}"
        ) from error
