"""Adapters registered by name and imported lazily.

A vendor SDK (``natnet``, ``pyspacemouse``, ``kortex_api``) is imported only when its adapter is
chosen in the config, so the daemon and the loopback backend run without any of them. Each entry
names a module and a factory ``create(config, context) -> adapter``.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, TypeVar

from adapters.base import AdapterInitError, RobotDescription

S = TypeVar("S")


@dataclass(frozen=True)
class AdapterContext:
    """What every adapter factory may use.

    Attributes:
        now_s: the daemon's monotonic clock [s]; adapters stamp samples with it on receipt.
        key_prefix: the Zenoh key prefix (``bodylink`` by default).
        zenoh_session: returns the daemon's shared Zenoh session (opened on first use), or None
            when the run has no Zenoh.
        robot: the arm's model data (joint count, limits, start pose), for robot adapters.
        config: the whole daemon configuration (``daemon.config.Config``), read-only.
        observe_state: registers a callback that receives every state message the daemon publishes,
            as a headset would see it (the simulated operator watches the display through this).
        submit_command: submits an operator command (``arm``, ``stop``, ...) to the daemon's command
            queue, as a person at the set-up would (the simulated participant arms through this).
    """

    now_s: Callable[[], float]
    key_prefix: str = "bodylink"
    zenoh_session: Callable[[], Any] | None = None
    robot: RobotDescription | None = None
    config: Any = None
    observe_state: Callable[[Callable[[Any], None]], None] | None = None
    submit_command: Callable[..., Any] | None = None
    _shared: dict[str, Any] = field(default_factory=dict, repr=False)

    def shared(self, key: str, make: Callable[[], S]) -> S:
        """One object per ``key`` for this daemon: two slots served by one device (or one simulated
        person) get the same instance."""
        if key not in self._shared:
            self._shared[key] = make()
        value: S = self._shared[key]
        return value

    def find_shared(self, key: str) -> Any | None:
        """The object shared under ``key`` if a factory made one (the loopback backend's simulated
        participant is ``simulated_operator``), else None."""
        return self._shared.get(key)


# slot -> kind -> "module:factory". A fixed table, not import-time registration: what exists is
# visible here, and nothing is imported until chosen.
_REGISTRY: dict[str, dict[str, str]] = {
    "body": {
        "simulated": "apps.participant.inputs:create_body_source",
        "natnet": "adapters.natnet.client:create",
        "hololens": "adapters.hololens.subscriber:create",
        "zenoh": "adapters.bridge.subscriber:create_body_source",
    },
    "joystick": {
        "simulated": "apps.participant.inputs:create_joystick_source",
        "spacemouse": "adapters.spacemouse.device:create",
        "zenoh": "adapters.bridge.subscriber:create_joystick_source",
    },
    "gaze": {
        "hololens": "adapters.hololens.gaze:create",
        "simulated": "apps.participant.gaze:create_gaze_source",
    },
    "robot": {
        "fake": "adapters.loopback.fake_robot:create",
        "kortex": "adapters.kinova.kortex_robot:create",
    },
}


def kinds(slot: str) -> list[str]:
    """The kinds registered for ``slot``, sorted."""
    return sorted(_REGISTRY.get(slot, {}))


def create(slot: str, config: Any, context: AdapterContext) -> Any:
    """Import the factory registered for ``config.kind`` in ``slot`` and build the adapter."""
    kind = config.kind
    try:
        target = _REGISTRY[slot][kind]
    except KeyError:
        raise AdapterInitError(kind, f"no {slot} adapter named {kind!r}; known: {kinds(slot)}") from None
    module_name, _, function_name = target.partition(":")
    module = importlib.import_module(module_name)
    factory: Callable[[Any, AdapterContext], Any] = getattr(module, function_name)
    return factory(config, context)
