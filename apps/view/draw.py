"""Draws a :class:`~apps.view.scene.Scene` in a viser server, keeping one scene node per object.

A node is made the first time its object appears and only moved afterwards (moving a node sends its
pose alone, a few dozen bytes, to each browser); an object absent from a later scene is hidden, not
removed, so it costs nothing when it comes back. Everything is in W, which the viewer's scene sets
z-up as the daemon's W is.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from apps.view.scene import Box, Frame, Points, Scene, Segments, Sphere

BODY_AXES_LENGTH_M = 0.1
BODY_AXES_RADIUS_M = 0.005


def wxyz(quat_xyzw: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
    """viser's quaternion order (w, x, y, z) of a message's (x, y, z, w)."""
    x, y, z, w = quat_xyzw
    return (w, x, y, z)


class SceneDrawer:
    """Keeps the viser scene equal to the last :class:`Scene` drawn.

    Args:
        scene_api: ``ViserServer.scene``.
    """

    def __init__(self, scene_api: Any) -> None:
        self._api = scene_api
        self._nodes: dict[str, Any] = {}
        # What each node was made with and cannot be moved into: a change makes it anew.
        self._shapes: dict[str, object] = {}
        self._visible: dict[str, bool] = {}
        # The last value set per (node, property): viser compares each new pose with numpy (about
        # 0.2 ms a call), so a value that did not change is not set again.
        self._set: dict[tuple[str, str], object] = {}

    def draw(self, scene: Scene) -> None:
        """Make, move, show or hide the nodes so that the browser shows ``scene``."""
        for sphere in scene.spheres:
            self._sphere(sphere)
        for segments in scene.segments:
            self._segments(segments)
        for points in scene.points:
            self._points(points)
        for box in scene.boxes:
            self._box(box)
        for frame in scene.frames:
            self._frame(frame)
        shown = scene.names()
        for name, node in self._nodes.items():
            visible = name in shown
            if self._visible.get(name) != visible:
                node.visible = visible
                self._visible[name] = visible

    def _made(self, name: str, shape: object) -> Any | None:
        """The node ``name`` if it exists with this shape; else None (a node of another shape is removed)."""
        node = self._nodes.get(name)
        if node is not None and self._shapes.get(name) == shape:
            return node
        if node is not None:
            node.remove()
        self._set = {key: value for key, value in self._set.items() if key[0] != name}
        self._shapes[name] = shape
        self._visible[name] = True
        return None

    def _move(self, name: str, node: Any, prop: str, value: object) -> None:
        """Set ``node.<prop>`` unless it holds ``value`` already (tuples and arrays compared by value)."""
        last = self._set.get((name, prop))
        if isinstance(value, np.ndarray):
            if isinstance(last, np.ndarray) and last.shape == value.shape and np.array_equal(last, value):
                return
        elif last == value:
            return
        setattr(node, prop, value)
        self._set[(name, prop)] = value

    def _sphere(self, sphere: Sphere) -> None:
        node = self._made(sphere.name, (sphere.radius_m, sphere.rgb, sphere.opacity))
        if node is None:
            opacity = None if sphere.opacity >= 1.0 else sphere.opacity
            self._nodes[sphere.name] = self._api.add_icosphere(
                sphere.name, radius=sphere.radius_m, color=sphere.rgb, opacity=opacity,
                position=sphere.centre_in_world, cast_shadow=False, receive_shadow=False,
            )  # fmt: skip
            return
        self._move(sphere.name, node, "position", sphere.centre_in_world)

    def _segments(self, segments: Segments) -> None:
        shape = (segments.points_in_world.shape, segments.rgb, segments.thickness_m)
        node = self._made(segments.name, shape)
        if node is None:
            self._nodes[segments.name] = self._api.add_line_segments(
                segments.name, points=segments.points_in_world.astype(np.float32),
                colors=segments.rgb, thickness=segments.thickness_m,
            )  # fmt: skip
            return
        self._move(segments.name, node, "points", segments.points_in_world.astype(np.float32))

    def _points(self, points: Points) -> None:
        node = self._made(points.name, (points.points_in_world.shape, points.rgb, points.diameter_m))
        if node is None:
            self._nodes[points.name] = self._api.add_point_cloud(
                points.name, points=points.points_in_world.astype(np.float32), colors=points.rgb,
                point_size=points.diameter_m, point_shape="circle", precision="float32",
            )  # fmt: skip
            return
        self._move(points.name, node, "points", points.points_in_world.astype(np.float32))

    def _box(self, box: Box) -> None:
        node = self._made(box.name, (box.half_extents_m, box.rgb, box.wireframe, box.opacity))
        if node is None:
            dimensions = tuple(2.0 * h for h in box.half_extents_m)
            opacity = None if box.opacity >= 1.0 else box.opacity
            self._nodes[box.name] = self._api.add_box(
                box.name, color=box.rgb, dimensions=dimensions, wireframe=box.wireframe, opacity=opacity,
                position=box.centre_in_world, wxyz=wxyz(box.quat_xyzw), cast_shadow=False,
                receive_shadow=False,
            )  # fmt: skip
            return
        self._move(box.name, node, "position", box.centre_in_world)
        self._move(box.name, node, "wxyz", wxyz(box.quat_xyzw))

    def _frame(self, frame: Frame) -> None:
        node = self._made(frame.name, "frame")
        if node is None:
            self._nodes[frame.name] = self._api.add_frame(
                frame.name, axes_length=BODY_AXES_LENGTH_M, axes_radius=BODY_AXES_RADIUS_M,
                position=frame.position_in_world, wxyz=wxyz(frame.quat_xyzw),
            )  # fmt: skip
            return
        self._move(frame.name, node, "position", frame.position_in_world)
        self._move(frame.name, node, "wxyz", wxyz(frame.quat_xyzw))
