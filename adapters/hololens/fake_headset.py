"""A fake HoloLens app: publishes head poses from its own Zenoh session, like the real headset does.

It writes the same JSON messages (``protocol.headset``) on the same keys, in either axis
convention, and declares the headset's liveliness token, so tests and loopback runs exercise the
real adapter end to end. Poses are given in the right-handed convention (x forward, y left, z up)
and converted to Unity's axes when the fake plays a Unity app, the inverse of what the adapter does.

Run as a script to drive a daemon by hand: ``python -m adapters.hololens.fake_headset --connect
tcp/127.0.0.1:7447`` publishes a head slowly turning left and right at 60 Hz.
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Sequence
from typing import Any

from adapters.hololens.frames import position_right_handed_to_unity, quat_right_handed_to_unity
from daemon.config.models import ZenohConfig
from daemon.output.zenoh_security import ZenohSecurityConfig
from daemon.output.zenoh_session import zenoh_config as daemon_zenoh_config
from protocol.headset import HeadsetFrame, HeadsetPoseMessage, TrackingState, encode_headset_pose
from protocol.keys import Keys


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
    """

    def __init__(
        self,
        connect: Sequence[str] = (),
        listen: Sequence[str] = (),
        key_prefix: str = "bodylink",
        frame: HeadsetFrame = "unity_left_handed",
        clock: Any = time.monotonic,
        security: ZenohSecurityConfig | None = None,
    ) -> None:
        self._keys = Keys(key_prefix)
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
        self._token = self._session.liveliness().declare_token(self._keys.headset_alive)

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
        self.publish_raw(encode_headset_pose(message))
        return message

    def publish_raw(self, payload: bytes) -> None:
        """Publish arbitrary bytes on the pose key (tests send malformed payloads this way)."""
        if self._publisher is None:
            raise RuntimeError("FakeHeadset is not open")
        self._publisher.put(payload)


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
    args = parser.parse_args(argv)
    security = (
        ZenohSecurityConfig(user=args.user, password_file=args.password_file) if args.user else None
    )
    with FakeHeadset(
        connect=args.connect or ["tcp/127.0.0.1:7447"],
        key_prefix=args.prefix,
        frame=args.frame,
        security=security,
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
