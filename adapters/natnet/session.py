"""Which streaming id the chosen rigid body has, and how long that answer holds.

Motive gives every rigid body a streaming id when it loads its assets. A Motive restarted on the
same PC (a new process on the same address) or an edited asset list can give the thorax another id
and its old id to another body. So **an id is valid only for the server session it was resolved
in**. A new session begins, whatever else happened, with:

- ``server_info``: every SERVERINFO (it answers a connect, and whoever answers may be a new process),
- ``reconnect``: every connect the client sends once it has had a server (frames had stopped: the
  answer may be lost, and a new process's frames could arrive before it),
- ``frame_counter_restarted``: a frame number more than :data:`FRAME_COUNTER_RESTART_FRAMES` below
  the highest one of the session (the only sign of a restarted Motive a multicast client gets: it
  never connects),
- ``tracked_models_changed``: a frame with that bit set (frame params bit 1).

A new session has no id until its model definitions (MODELDEF) arrive: the client asks for them at
once, and no frame gives a sample meanwhile (health ``no_model_def``). By name, the definitions give
the name's id; by id, they must define that id under the asset name it had when it was first
resolved (a configured id that now names another asset is that other body: ``unknown_body``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from adapters.natnet.model_def import ModelDef
from common.reasons import Health

#: A frame number this far below the last one is a new frame counter, not a late datagram: UDP
#: reorders by a few datagrams, never by 100 frames (0.28 s at Motive's fastest 360 Hz).
FRAME_COUNTER_RESTART_FRAMES = 100


@dataclass(frozen=True, slots=True)
class Binding:
    """The chosen body's streaming id in one server session (replaced whole: any thread may read it).

    Attributes:
        session: the number of that session (1 for the first).
        body_id: the id frames carry for the body; None until the session's model definitions give it.
        problem: why there is no id (``no_model_def``, ``unknown_body``); None when ``body_id`` is set.
        detail: what the model definitions said, for the log.
    """

    session: int
    body_id: int | None = None
    problem: Health | None = Health.NO_MODEL_DEF
    detail: str = "the model definitions of the first session have not arrived"


class ServerSessions:
    """The server sessions a client has seen and the chosen body's id in the current one.

    Not thread-safe: one thread (the client's reader) calls the methods; :attr:`binding` may be read
    from any thread.

    Args:
        rigid_body_id: the configured streaming id, or None.
        rigid_body_name: the configured asset name, or None (exactly one of the two is set).
        models_changed_holdoff_s: once the "tracked models changed" bit began a session, it begins
            none for this long [s] (the bit can stay set for several frames of one change).
    """

    def __init__(
        self, rigid_body_id: int | None, rigid_body_name: str | None, models_changed_holdoff_s: float
    ) -> None:
        if (rigid_body_id is None) == (rigid_body_name is None):
            raise ValueError("exactly one of rigid_body_id and rigid_body_name")
        self._id = rigid_body_id
        self._name = rigid_body_name
        self._holdoff_s = models_changed_holdoff_s
        self._binding = Binding(1)
        self._highest_frame_number: int | None = None  # of the current session
        self._holdoff_until_s = -math.inf
        self._name_of_id: str | None = None  # a configured id's asset name when first resolved

    @property
    def binding(self) -> Binding:
        return self._binding

    @property
    def selector(self) -> str:
        """The configured body, for messages: ``'thorax'`` or ``id 1``."""
        return repr(self._name) if self._name is not None else f"id {self._id}"

    # -- what ends a session --------------------------------------------------------------------

    def begin(self, reason: str) -> Binding:
        """Begin a new session (``reason``: one of the module's list); it has no id yet."""
        detail = f"{reason}: the model definitions of this session have not arrived"
        self._binding = Binding(self._binding.session + 1, detail=detail)
        # The counter is compared within a session only: a new process numbers its frames anew.
        self._highest_frame_number = None
        return self._binding

    def frame_ends_session(
        self, frame_number: int, tracked_models_changed: bool, receive_time_s: float
    ) -> str | None:
        """Note a frame received at ``receive_time_s`` [s], before its sample is taken.

        Returns why it ends the current session (``frame_counter_restarted``,
        ``tracked_models_changed``) or None; the caller then begins a new one.
        """
        # Against the highest number so far: a late datagram must not lower the mark.
        highest = self._highest_frame_number
        if highest is not None and highest - frame_number > FRAME_COUNTER_RESTART_FRAMES:
            self._highest_frame_number = frame_number
            return "frame_counter_restarted"
        self._highest_frame_number = frame_number if highest is None else max(highest, frame_number)
        if tracked_models_changed and receive_time_s >= self._holdoff_until_s:
            self._holdoff_until_s = receive_time_s + self._holdoff_s
            return "tracked_models_changed"
        return None

    # -- resolving ------------------------------------------------------------------------------

    def resolve(self, model_def: ModelDef) -> Binding:
        """The current session's model definitions arrived: the body's id in this session, or why none."""
        session = self._binding.session
        if self._name is not None:
            body_id = model_def.rigid_body_ids_by_name().get(self._name)
            if body_id is None:
                binding = Binding(
                    session, None, Health.UNKNOWN_BODY, f"no rigid body is named {self._name!r}"
                )
            else:
                binding = Binding(session, body_id, None, f"{self._name!r} is id {body_id}")
        else:
            names = [body.name for body in model_def.rigid_bodies if body.id == self._id]
            if not names:
                binding = Binding(session, None, Health.UNKNOWN_BODY, f"no rigid body has id {self._id}")
            elif self._name_of_id is not None and names[0] != self._name_of_id:
                detail = f"id {self._id} is now {names[0]!r}, not {self._name_of_id!r} as when first resolved"
                binding = Binding(session, None, Health.UNKNOWN_BODY, detail)
            else:
                self._name_of_id = names[0]
                binding = Binding(session, self._id, None, f"id {self._id} is {names[0]!r}")
        self._binding = binding
        return binding
