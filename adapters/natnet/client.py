"""The OptiTrack body-pose adapter: one Motive rigid body as a ``BodyPoseSource``.

A reader thread (started in :meth:`NatNetBodySource.open`, joined in :meth:`~NatNetBodySource.close`)
owns the sockets. It connects (NAT_CONNECT, answered by SERVERINFO with the protocol version),
asks for the model definitions, keeps a unicast stream alive, and decodes every datagram.
The body's streaming id is valid only for the server session it was resolved in (see ``session``):
a SERVERINFO, a reconnect, a frame counter that starts again or the "tracked models changed" bit
begins a new session, and the id is resolved again from that session's model definitions, which
the thread asks for at once; until they arrive no frame gives a sample.
A frame in which the chosen body is present *and* tracked becomes a :class:`PoseSample` in W,
stamped on receipt with the daemon's clock, in a :class:`LatestValue`; the loop reads it with
:meth:`~NatNetBodySource.latest`. Anything malformed is dropped and counted, never raised.

Transport (see ``transport``): unicast, the default, sends commands from one socket to Motive's
command port and receives everything on it, frames included; multicast also joins the group on
the data port.
"""

from __future__ import annotations

import logging
import math
import selectors
import socket
import threading
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass

from adapters.base import AdapterInitError, LatestValue, PoseSample
from adapters.natnet.config import NatNetConfig
from adapters.natnet.frames import Registration, motive_pose_in_world
from adapters.natnet.packets import (
    MAX_PACKET_BYTES,
    FrameOfData,
    MessageId,
    ModelDef,
    NatNetDecodeError,
    NatNetVersion,
    ServerInfo,
    decode_frame_of_data,
    decode_model_def,
    decode_server_info,
    encode_connect,
    encode_request,
    split_packet,
)
from adapters.natnet.session import Binding, ServerSessions
from adapters.natnet.transport import open_command_socket, open_multicast_socket
from adapters.natnet.wire import OLDEST_SUPPORTED
from adapters.registry import AdapterContext
from common.reasons import DropReason, Health

logger = logging.getLogger(__name__)

# One byte over the limit: recvfrom() truncates silently, so only a bigger buffer shows an
# oversized datagram (which split_packet then refuses).
_RECV_BUFFER_BYTES = MAX_PACKET_BYTES + 1
_NEVER = -math.inf


@dataclass(frozen=True, slots=True)
class _FrameStatus:
    """What the last frame said about the chosen body (replaced whole, read under a lock)."""

    receive_time_s: float | None = None
    body_reason: str | None = None


class NatNetBodySource:
    """One Motive rigid body, in the world frame W.

    ``health()`` reasons: ``closed``, ``no_server`` (no SERVERINFO yet), ``unsupported_version``,
    ``no_frames`` (none for ``frame_timeout_s``), ``no_model_def`` (the model definitions of the
    current server session have not arrived: the body's id is not resolved for it yet),
    ``unknown_body`` (they do not define the configured body), ``missing`` (the body is not in the
    frame), ``occluded`` (in the frame, tracking flag clear), ``invalid_pose``; None when the last
    frame gave a sample.

    Args:
        config: the adapter configuration.
        now_s: the daemon's monotonic clock [s]; every sample is stamped with it on receipt.
    """

    def __init__(self, config: NatNetConfig, now_s: Callable[[], float]) -> None:
        self.config = config
        self._now_s = now_s
        registration = config.motive_in_world
        self._registration = Registration(registration.position_m, registration.quat_xyzw)
        self._forced_version = (
            NatNetVersion.parse(config.protocol_version) if config.protocol_version else None
        )
        self._server = (config.server_address, config.command_port)
        self._latest: LatestValue[PoseSample] = LatestValue()
        self._lock = threading.Lock()
        self._frame_status = _FrameStatus()
        self._drop_reasons: Counter[str] = Counter()
        self._last_drop_reason: str | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._sockets: list[socket.socket] = []
        # Written by the reader thread only.
        self.frames_received = 0
        self.socket_errors = 0
        self.server_info: ServerInfo | None = None
        self.model_def: ModelDef | None = None
        self._sessions = ServerSessions(config.rigid_body_id, config.rigid_body_name, config.connect_retry_s)
        self._next_connect_s = _NEVER
        self._next_model_def_s = _NEVER
        self._next_keepalive_s = _NEVER

    # -- BodyPoseSource -------------------------------------------------------------------------

    def open(self) -> None:
        """Bind the sockets and start the reader thread (which connects to Motive)."""
        if self._thread is not None:
            return
        try:
            config = self.config
            self._sockets = [open_command_socket(config.local_address, config.socket_timeout_s)]
            if config.use_multicast:
                self._sockets.append(
                    open_multicast_socket(
                        config.multicast_group,
                        config.local_address,
                        config.data_port,
                        config.socket_timeout_s,
                    )
                )
        except OSError as error:
            self._close_sockets()
            raise AdapterInitError(
                "natnet", f"cannot open sockets on {self.config.local_address}: {error}"
            ) from error
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="natnet-reader", daemon=True)
        self._thread.start()

    def close(self) -> None:
        """Stop and join the reader thread, tell a unicast server goodbye, close the sockets."""
        thread = self._thread
        if thread is None:
            return
        self._stop.set()
        thread.join(timeout=10 * self.config.socket_timeout_s + 1.0)
        if thread.is_alive():
            logger.warning("natnet: reader thread did not stop in time")
        if not self.config.use_multicast and self._sockets:
            self._send(self._sockets[0], encode_request(MessageId.DISCONNECT))
        self._close_sockets()
        self._thread = None

    def latest(self, now_s: float) -> PoseSample | None:
        """The newest tracked pose (None before the first one); its age is the caller's to judge."""
        return self._latest.get()

    def health(self, now_s: float) -> str | None:
        if self._thread is None:
            return Health.CLOSED
        version = self.natnet_version
        if version is None:
            return Health.NO_SERVER
        if version < OLDEST_SUPPORTED:
            return Health.UNSUPPORTED_VERSION
        with self._lock:
            status = self._frame_status
        if status.receive_time_s is None or now_s - status.receive_time_s > self.config.frame_timeout_s:
            return Health.NO_FRAMES
        # The session may have changed since the last frame (a SERVERINFO): say so at once.
        binding = self._sessions.binding
        if binding.body_id is None:
            return binding.problem
        return status.body_reason

    # -- counters and state ---------------------------------------------------------------------

    @property
    def natnet_version(self) -> NatNetVersion | None:
        """The protocol version frames are decoded with (forced by the config, or from SERVERINFO)."""
        if self._forced_version is not None:
            return self._forced_version
        info = self.server_info
        return None if info is None else info.natnet_version

    @property
    def binding(self) -> Binding:
        """The chosen body's id in the current server session (None while it is not resolved)."""
        return self._sessions.binding

    @property
    def packets_dropped(self) -> int:
        return self._latest.dropped

    @property
    def dropped(self) -> int:
        """Packets dropped so far (the name every input adapter reports its drops under)."""
        return self.packets_dropped

    @property
    def last_drop_reason(self) -> str | None:
        """Why the newest dropped packet was dropped (a short word, as in ``counters()``); None before any."""
        with self._lock:
            return self._last_drop_reason

    @property
    def samples_received(self) -> int:
        return self._latest.received

    def counters(self) -> dict[str, int]:
        """Frames decoded, samples handed out, packets dropped (in total and by reason), socket errors,
        server sessions begun."""
        with self._lock:
            reasons = {f"dropped_{reason}": count for reason, count in self._drop_reasons.items()}
        return {
            "frames_received": self.frames_received,
            "samples_received": self.samples_received,
            "packets_dropped": self.packets_dropped,
            "socket_errors": self.socket_errors,
            "server_sessions": self._sessions.binding.session,
            **reasons,
        }

    # -- datagram handling (reader thread) ------------------------------------------------------

    def handle_datagram(self, data: bytes, sender_ip: str, receive_time_s: float) -> None:
        """Process one datagram received at ``receive_time_s`` [s]; never raises.

        The reader thread calls this; a replay may too, from one thread at a time.
        """
        if sender_ip != self.config.server_address:
            self._drop(DropReason.FOREIGN_SENDER, f"datagram from {sender_ip}")
            return
        try:
            message_id, payload = split_packet(data)
            if message_id is MessageId.SERVERINFO:
                self._on_server_info(decode_server_info(payload))
            elif message_id in (MessageId.MODELDEF, MessageId.FRAMEOFDATA):
                version = self.natnet_version
                if version is None or version < OLDEST_SUPPORTED:
                    self._drop(
                        DropReason.NO_USABLE_VERSION, f"{message_id.name} with NatNet version {version}"
                    )
                elif message_id is MessageId.MODELDEF:
                    self._on_model_def(decode_model_def(payload, version))
                else:
                    self._on_frame(decode_frame_of_data(payload, version), receive_time_s)
            # Responses, message strings and echoed requests carry nothing for this adapter.
        except NatNetDecodeError as error:
            self._drop(DropReason.MALFORMED, str(error))
        except Exception:  # a bug must not kill the reader thread: count it, log it, go on
            logger.exception("natnet: error while handling a datagram")
            self._drop(DropReason.INTERNAL_ERROR, "see the logged traceback")

    def _on_server_info(self, info: ServerInfo) -> None:
        if info != self.server_info:
            logger.info(
                "natnet: %s %s speaks NatNet %s",
                info.app_name,
                ".".join(map(str, info.app_version)),
                info.natnet_version,
            )
            if info.natnet_version < OLDEST_SUPPORTED:
                logger.error(
                    "natnet: NatNet %s is not supported (need %s or newer)",
                    info.natnet_version,
                    OLDEST_SUPPORTED,
                )
        self.server_info = info
        self._begin_session("server_info")

    def _begin_session(self, reason: str) -> None:
        """A new server session: its ids may be others; ask for its model definitions right away."""
        had_id = self._sessions.binding.body_id is not None
        binding = self._sessions.begin(reason)
        self._next_model_def_s = _NEVER
        # Worth a line when an id is dropped; not while connects go unanswered, once a second.
        logger.log(
            logging.INFO if had_id else logging.DEBUG,
            "natnet: server session %d (%s): no sample until its model definitions resolve %s",
            binding.session,
            reason,
            self._sessions.selector,
        )

    def _on_model_def(self, model_def: ModelDef) -> None:
        self.model_def = model_def
        before = self._sessions.binding
        binding = self._sessions.resolve(model_def)
        if (binding.body_id, binding.problem) != (before.body_id, before.problem):
            logger.log(
                logging.INFO if binding.body_id is not None else logging.WARNING,
                "natnet: server session %d: %s",
                binding.session,
                binding.detail,
            )

    def _on_frame(self, frame: FrameOfData, receive_time_s: float) -> None:
        ended = self._sessions.frame_ends_session(
            frame.frame_number, frame.tracked_models_changed, receive_time_s
        )
        if ended is not None:
            self._begin_session(ended)
        reason = self._take_sample(frame, receive_time_s)
        with self._lock:
            self._frame_status = _FrameStatus(receive_time_s, reason)
        # Counted last: whoever sees the count grow also sees the frame's sample and status.
        self.frames_received += 1

    def _take_sample(self, frame: FrameOfData, receive_time_s: float) -> str | None:
        """Put the chosen body's pose into the mailbox; return why not, or None if it was put."""
        binding = self._sessions.binding
        if binding.body_id is None:
            return binding.problem
        body = frame.rigid_body(binding.body_id)
        if body is None:
            return Health.MISSING
        if not body.tracking_valid:
            return Health.OCCLUDED
        try:
            position, quat = motive_pose_in_world(body.position_m, body.quat_xyzw, self._registration)
        except ValueError as error:
            self._drop(DropReason.INVALID_POSE, str(error))
            return DropReason.INVALID_POSE
        self._latest.put(PoseSample(position, quat, receive_time_s, frame.timestamp_s, frame.frame_number))
        return None

    def _drop(self, reason: DropReason, detail: str) -> None:
        self._latest.count_dropped()
        with self._lock:
            self._drop_reasons[reason] += 1
            self._last_drop_reason = reason
            first = self._drop_reasons[reason] == 1
        # The first of each kind is worth a warning; a flood of them is not worth a log line each.
        logger.log(
            logging.WARNING if first else logging.DEBUG, "natnet: dropped a packet (%s): %s", reason, detail
        )

    # -- sockets and the reader thread ----------------------------------------------------------

    def _close_sockets(self) -> None:
        for sock in self._sockets:
            sock.close()
        self._sockets = []

    def _send(self, sock: socket.socket, packet: bytes) -> None:
        try:
            sock.sendto(packet, self._server)
        except OSError as error:
            self.socket_errors += 1
            logger.debug("natnet: send to %s failed: %s", self._server, error)

    def _send_due_requests(self, now_s: float) -> None:
        command_socket = self._sockets[0]
        with self._lock:
            last_frame_s = self._frame_status.receive_time_s
        # Connect until frames flow; reconnecting also recovers from a Motive restart, which
        # forgets its unicast clients.
        frames_flow = last_frame_s is not None and now_s - last_frame_s <= self.config.connect_retry_s
        if (self.server_info is None or not frames_flow) and now_s >= self._next_connect_s:
            if self.server_info is not None:
                # Whoever answers may be a new process (and its answer may be lost).
                self._begin_session("reconnect")
            self._send(command_socket, encode_connect())
            self._next_connect_s = now_s + self.config.connect_retry_s
        model_def_wanted = self._sessions.binding.problem == Health.NO_MODEL_DEF
        if self.natnet_version is not None and model_def_wanted and now_s >= self._next_model_def_s:
            self._send(command_socket, encode_request(MessageId.REQUEST_MODELDEF))
            self._next_model_def_s = now_s + self.config.connect_retry_s
        if not self.config.use_multicast and self.server_info is not None and now_s >= self._next_keepalive_s:
            self._send(command_socket, encode_request(MessageId.KEEPALIVE))
            self._next_keepalive_s = now_s + self.config.keepalive_interval_s

    def _receive(self, sock: socket.socket) -> None:
        try:
            data, address = sock.recvfrom(_RECV_BUFFER_BYTES)
        except (BlockingIOError, TimeoutError):
            return
        except OSError as error:  # e.g. Windows reports an ICMP port-unreachable here
            self.socket_errors += 1
            logger.debug("natnet: receive failed: %s", error)
            self._stop.wait(self.config.socket_timeout_s)
            return
        self.handle_datagram(data, str(address[0]), self._now_s())

    def _run(self) -> None:
        selector = selectors.DefaultSelector()
        for sock in self._sockets:
            selector.register(sock, selectors.EVENT_READ)
        try:
            while not self._stop.is_set():
                try:
                    self._send_due_requests(self._now_s())
                    for key, _ in selector.select(self.config.socket_timeout_s):
                        self._receive(key.fileobj)  # type: ignore[arg-type]
                except Exception:  # nothing may end this thread but close()
                    logger.exception("natnet: reader thread error")
                    self._stop.wait(self.config.socket_timeout_s)
        finally:
            selector.close()


def create(config: NatNetConfig, context: AdapterContext) -> NatNetBodySource:
    """Registry factory for ``inputs.body.kind: natnet``."""
    if not isinstance(config, NatNetConfig):
        raise AdapterInitError("natnet", f"expected a NatNetConfig, got {type(config).__name__}")
    return NatNetBodySource(config, context.now_s)
