"""A fake HoloLens app: publishes head poses from its own Zenoh session, like the real headset does.

It writes the same JSON messages (``protocol.headset``, and the gaze rays of ``protocol.gaze``) on the
same keys, in either axis
convention, and declares the headset's liveliness token, so tests and loopback runs exercise the
real adapter end to end. Poses are given in the right-handed convention (x forward, y left, z up)
and converted to Unity's axes when the fake plays a Unity app, the inverse of what the adapter does.

With ``json_utility=True`` the fake writes each message as Unity's ``JsonUtility.ToJson`` does for
the README's C# ``HeadsetPose`` class (:func:`json_utility_payload`): every field, ``""`` for a
string never set, ``0`` for a counter never set, floats widened from single precision. With
``liveliness=False`` it plays an app that forgot its liveliness token.

Run as a script to drive a daemon by hand: ``python -m apps.fake_headset --connect
tcp/127.0.0.1:7447`` publishes a head slowly turning left and right at 60 Hz.
"""

from __future__ import annotations

import argparse
import json
import math
import struct
import time
from collections.abc import Sequence
from typing import Any

from adapters.hololens.frames import position_right_handed_to_unity, quat_right_handed_to_unity
from daemon.config.models import ZenohConfig
from daemon.report.zenoh_security import ZenohSecurityConfig
from daemon.report.zenoh_session import zenoh_config as daemon_zenoh_config
from protocol.gaze import HeadsetGazeMessage, encode_headset_gaze
from protocol.headset import HeadsetFrame, HeadsetPoseMessage, TrackingState, encode_headset_pose
from protocol.keys import Keys


def _single(value: float) -> float:
    """``value`` as a C# ``float`` holds it (IEEE single precision), widened back to a double."""
    return float(struct.unpack("<f", struct.pack("<f", value))[0])


def json_utility_payload(message: HeadsetPoseMessage) -> bytes:
    """What Unity's ``JsonUtility.ToJson`` writes for the C# class below holding ``message``.

    .. code-block:: csharp

        [Serializable] public class HeadsetPose {
            public int schema_version = 1;
            public double t_device_s;
            public string frame = "unity_left_handed";
            public float[] position = new float[3];
            public float[] quat_xyzw = new float[4];
            public string tracking;
            public string world_anchor_id;
            public int relocalization_count;
            public int frame_number;
        }

    Every field in declaration order, no spaces, no null: an unset string is ``""`` and an unset
    counter ``0``; a ``float`` is widened to a double (0.1f arrives as 0.10000000149011612).
    """
    document = {
        "schema_version": message.schema_version,
        "t_device_s": message.t_device_s,
        "frame": message.frame,
        "position": [_single(value) for value in message.position],
        "quat_xyzw": [_single(value) for value in message.quat_xyzw],
        "tracking": message.tracking or "",
        "world_anchor_id": message.world_anchor_id or "",
        "relocalization_count": message.relocalization_count or 0,
        "frame_number": message.frame_number or 0,
    }
    return json.dumps(document, separators=(",", ":")).encode()


def zenoh_config(
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    mode: str = "peer",
    multicast_scouting: bool = False,
    security: ZenohSecurityConfig | None = None,
) -> Any:
    """A ``zenoh.Config`` that reaches peers only through the given endpoints (no gossip, no multicast).

    Args:
        listen: endpoints to listen on, like ``tcp/127.0.0.1:7447``.
        connect: endpoints to connect to.
        mode: ``peer``, ``client`` or ``router``.
        multicast_scouting: enable multicast scouting (off for hermetic tests).
        security: the app's own credentials (``user``, ``password_file``) for a daemon that
            authenticates its peers; None: none.
    """
    # The daemon's own builder, so a fake headset and the daemon cannot disagree on what "hermetic" means.
    settings = ZenohConfig(
        mode=mode,  # validated by the model (peer, client or router)
        listen=tuple(listen),
        connect=tuple(connect),
        multicast_scouting=multicast_scouting,
        security=security or ZenohSecurityConfig(),
    )
    return daemon_zenoh_config(settings)


class FakeHeadset:
    """A headset app on its own Zenoh session.

    Args:
        connect: endpoints of the daemon (or a router) to connect to.
        listen: endpoints to listen on (none by default: the app dials out).
        key_prefix: the bodylink key prefix.
        frame: the axis convention the app writes its messages in.
        clock: the headset's own clock for ``t_device_s`` [s] (``time.monotonic`` by default; it
            is a different time line from the daemon's, as on the real device).
        security: the app's credentials for a daemon that authenticates peers (``zenoh.security``).
        json_utility: write each message as Unity's ``JsonUtility`` does (:func:`json_utility_payload`).
        liveliness: declare the liveliness token on open (False: an app that forgot it; see
            :meth:`set_alive`).
    """

    def __init__(
        self,
        connect: Sequence[str] = (),
        listen: Sequence[str] = (),
        key_prefix: str = "bodylink",
        frame: HeadsetFrame = "unity_left_handed",
        clock: Any = time.monotonic,
        security: ZenohSecurityConfig | None = None,
        json_utility: bool = False,
        liveliness: bool = True,
    ) -> None:
        self._keys = Keys(key_prefix)
        self.json_utility = json_utility
        self._liveliness = liveliness
        self._security = security
        self._connect = tuple(connect)
        self._listen = tuple(listen)
        self.frame: HeadsetFrame = frame
        self._clock = clock
        self._session: Any = None
        self._publisher: Any = None
        self._token: Any = None
        self._frame_number = 0

    def open(self) -> None:
        """Open the session, declare the pose publisher and the liveliness token."""
        import zenoh

        self._session = zenoh.open(zenoh_config(self._listen, self._connect, security=self._security))
        # DROP + REAL_TIME + express, as the real app should: a stale head pose is worth nothing,
        # so never block the app's render loop behind one.
        self._publisher = self._session.declare_publisher(
            self._keys.headset_pose,
            encoding=zenoh.Encoding.APPLICATION_JSON,
            congestion_control=zenoh.CongestionControl.DROP,
            priority=zenoh.Priority.REAL_TIME,
            express=True,
        )
        if self._liveliness:
            self.set_alive(True)

    def set_alive(self, alive: bool) -> None:
        """Declare (True) or undeclare (False) the liveliness token, as an app that starts or stops
        saying it is connected. Idempotent."""
        if self._session is None:
            raise RuntimeError("FakeHeadset is not open")
        if alive and self._token is None:
            self._token = self._session.liveliness().declare_token(self._keys.headset_alive)
        elif not alive and self._token is not None:
            token, self._token = self._token, None
            token.undeclare()

    def close(self) -> None:
        """Close the session: the token disappears, as when the app quits. Idempotent."""
        session, self._session = self._session, None
        self._publisher = None
        self._token = None
        if session is not None:
            session.close()

    def __enter__(self) -> FakeHeadset:
        self.open()
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def message(
        self,
        position_head_in_headset_world: Sequence[float],
        quat_head_in_headset_world_xyzw: Sequence[float],
        *,
        frame: HeadsetFrame | None = None,
        tracking: TrackingState | None = "tracked",
        world_anchor_id: str | None = None,
        relocalization_count: int | None = 0,
    ) -> HeadsetPoseMessage:
        """The message the app would send for a right-handed head pose in W_AR.

        Args:
            position_head_in_headset_world: head origin in W_AR, right-handed (x forward, y left, z up) [m].
            quat_head_in_headset_world_xyzw: head orientation in W_AR, right-handed (x, y, z, w).
            frame: convention to write the message in (default: the fake's own).
            tracking: tracking state to report.
            world_anchor_id: id of W_AR to report.
            relocalization_count: re-localisation counter to report.
        """
        frame = self.frame if frame is None else frame
        if frame == "unity_left_handed":
            position = position_right_handed_to_unity(position_head_in_headset_world).tolist()
            quat_xyzw = quat_right_handed_to_unity(quat_head_in_headset_world_xyzw).tolist()
        else:
            position = [float(value) for value in position_head_in_headset_world]
            quat_xyzw = [float(value) for value in quat_head_in_headset_world_xyzw]
        self._frame_number += 1
        return HeadsetPoseMessage(
            t_device_s=float(self._clock()),
            frame=frame,
            position=(float(position[0]), float(position[1]), float(position[2])),
            quat_xyzw=(float(quat_xyzw[0]), float(quat_xyzw[1]), float(quat_xyzw[2]), float(quat_xyzw[3])),
            tracking=tracking,
            world_anchor_id=world_anchor_id,
            relocalization_count=relocalization_count,
            frame_number=self._frame_number,
        )

    def publish_pose(
        self,
        position_head_in_headset_world: Sequence[float],
        quat_head_in_headset_world_xyzw: Sequence[float],
        **fields: Any,
    ) -> HeadsetPoseMessage:
        """Publish a right-handed head pose in W_AR (see :meth:`message` for the keyword fields)."""
        message = self.message(position_head_in_headset_world, quat_head_in_headset_world_xyzw, **fields)
        self.publish_raw(json_utility_payload(message) if self.json_utility else encode_headset_pose(message))
        return message

    def gaze_message(
        self,
        origin_in_headset_world: Sequence[float],
        direction_in_headset_world: Sequence[float],
        *,
        frame: HeadsetFrame | None = None,
        tracking: TrackingState | None = "tracked",
    ) -> HeadsetGazeMessage:
        """The gaze message the app would send for a right-handed ray in W_AR (``protocol.gaze``).

        Args:
            origin_in_headset_world: where the ray starts, right-handed (x forward, y left, z up) [m].
            direction_in_headset_world: where it points, right-handed (any length above the minimum).
            frame: convention to write the message in (default: the fake's own).
            tracking: eye tracking state to report.
        """
        frame = self.frame if frame is None else frame
        if frame == "unity_left_handed":
            # A direction changes axes as a position does (the map is linear).
            origin = position_right_handed_to_unity(origin_in_headset_world).tolist()
            direction = position_right_handed_to_unity(direction_in_headset_world).tolist()
        else:
            origin = [float(value) for value in origin_in_headset_world]
            direction = [float(value) for value in direction_in_headset_world]
        return HeadsetGazeMessage(
            t_device_s=float(self._clock()),
            frame=frame,
            origin=(float(origin[0]), float(origin[1]), float(origin[2])),
            direction=(float(direction[0]), float(direction[1]), float(direction[2])),
            tracking=tracking,
            frame_number=self._frame_number,
        )

    def publish_gaze(
        self,
        origin_in_headset_world: Sequence[float],
        direction_in_headset_world: Sequence[float],
        **fields: Any,
    ) -> HeadsetGazeMessage:
        """Publish a right-handed gaze ray in W_AR on ``<prefix>/headset/gaze`` (dropped when congested,
        as the poses are: a stale gaze is worth nothing)."""
        import zenoh

        if self._session is None:
            raise RuntimeError("FakeHeadset is not open")
        message = self.gaze_message(origin_in_headset_world, direction_in_headset_world, **fields)
        self._session.put(
            self._keys.headset_gaze,
            encode_headset_gaze(message),
            encoding=zenoh.Encoding.APPLICATION_JSON,
            congestion_control=zenoh.CongestionControl.DROP,
            priority=zenoh.Priority.REAL_TIME,
            express=True,
        )
        return message

    def publish_raw(self, payload: bytes) -> None:
        """Publish arbitrary bytes on the pose key (tests send malformed payloads this way).

        Unlike the poses (DROP), with BLOCK congestion control: a test counts every one of these
        at the daemon, and a large fragmented payload may not be dropped by a busy transport.
        """
        import zenoh

        if self._session is None or self._publisher is None:
            raise RuntimeError("FakeHeadset is not open")
        self._session.put(
            self._keys.headset_pose,
            payload,
            encoding=zenoh.Encoding.APPLICATION_JSON,
            congestion_control=zenoh.CongestionControl.BLOCK,
        )


def main(argv: Sequence[str] | None = None) -> None:
    """Publish a head turning left and right about 30 deg, at 60 Hz, until interrupted."""
    parser = argparse.ArgumentParser(description=main.__doc__)
    parser.add_argument("--connect", action="append", default=[], help="endpoint, e.g. tcp/127.0.0.1:7447")
    parser.add_argument("--prefix", default="bodylink")
    parser.add_argument(
        "--frame", choices=["unity_left_handed", "right_handed_z_up"], default="unity_left_handed"
    )
    parser.add_argument("--rate-hz", type=float, default=60.0)
    parser.add_argument("--user", help="the app's user name, for a daemon with zenoh.security")
    parser.add_argument("--password-file", help="a file holding its password (chmod 600)")
    parser.add_argument(
        "--json-utility", action="store_true", help="write the messages as Unity's JsonUtility does"
    )
    args = parser.parse_args(argv)
    security = (
        ZenohSecurityConfig(user=args.user, password_file=args.password_file) if args.user else None
    )
    with FakeHeadset(
        connect=args.connect or ["tcp/127.0.0.1:7447"],
        key_prefix=args.prefix,
        frame=args.frame,
        security=security,
        json_utility=args.json_utility,
    ) as app:
        start_s = time.monotonic()
        try:
            while True:
                yaw_rad = math.radians(30.0) * math.sin(0.5 * (time.monotonic() - start_s))
                app.publish_pose((0.0, 0.0, 1.6), (0.0, 0.0, math.sin(yaw_rad / 2), math.cos(yaw_rad / 2)))
                time.sleep(1.0 / args.rate_hz)
        except KeyboardInterrupt:
            pass


if __name__ == "__main__":
    main()
