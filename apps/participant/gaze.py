"""The simulated participant's gaze, for the attach gesture (``inputs.gaze.kind: simulated``).

What a person does who attaches the link by looking at the arm: while the link is attached they look
where they are going (the target, or the link's tip when there is none); when they see it detached
(a target reached with ``control.attach.detach_on_target``, a detach command) they look back at the
effector after a reaction time (``reaction_s``) and hold their eyes there until the display shows the
link attached again. A fixation is never exact: each ray scatters about its aim by ``scatter_deg``
(one sigma, seeded), a little more than an eye tracker's own error.

Like the rest of the participant it watches the daemon's state (the state stream, as a headset
wearer sees it), and it is a :class:`adapters.base.GazeSource`: a ray per state seen, stamped with
that state's time, which is when the daemon could have received it. The eyes sit ``eyes_above_body_m``
above the tracked body frame's origin.
"""

from __future__ import annotations

import math

import numpy as np

from adapters.base import AdapterInitError, GazeSample
from adapters.loopback.gaze_config import SimulatedGazeConfig
from adapters.registry import AdapterContext
from protocol.state import StateMessage


class SimulatedGaze:
    """The participant's eyes: a gaze source fed by the state stream.

    Args:
        config: the reaction time, the scatter, where the eyes are.
    """

    def __init__(self, config: SimulatedGazeConfig) -> None:
        self._config = config
        self._rng = np.random.default_rng(config.seed)
        self._scatter_rad = math.radians(config.scatter_deg)
        self._detached_since_s: float | None = None
        self._latest: GazeSample | None = None
        self.fixations_on_effector = 0  # states at which it looked at the effector

    def open(self) -> None:
        return None

    def close(self) -> None:
        return None

    def latest(self, now_s: float) -> GazeSample | None:
        return self._latest

    def health(self, now_s: float) -> str | None:
        return None

    def observe(self, state: StateMessage) -> None:
        """See one state: decide where to look, and look there (a new ray)."""
        body = state.body_pose_in_world
        if body is None:
            return  # nothing seen of oneself on the display: no ray to compute it from
        eyes = np.array(body.position) + np.array([0.0, 0.0, self._config.eyes_above_body_m])
        aim = self._aim(state)
        direction = aim - eyes
        norm = float(np.linalg.norm(direction))
        if norm < 1e-6:
            return
        self._latest = GazeSample(eyes, self._scattered(direction / norm), state.t)

    def _aim(self, state: StateMessage) -> np.ndarray:
        attach = state.attach
        detached = attach is not None and not attach.attached and state.status == "armed"
        if not detached:
            self._detached_since_s = None
        elif self._detached_since_s is None:
            self._detached_since_s = state.t
        since_s = self._detached_since_s
        if detached and since_s is not None and state.t - since_s >= self._config.reaction_s:
            self.fixations_on_effector += 1
            return np.array(state.effector_position_in_world)
        if state.target is not None:
            return np.array(state.target.position_in_world)
        return np.array(state.desired_position_in_world)

    def _scattered(self, direction: np.ndarray) -> np.ndarray:
        """``direction`` turned by a small random angle (one sigma ``scatter_deg``) about a random axis."""
        if self._scatter_rad == 0.0:
            return direction
        tilt = self._rng.normal(0.0, self._scatter_rad, size=2)
        helper = np.array([0.0, 0.0, 1.0]) if abs(direction[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        side = np.cross(direction, helper)
        side /= np.linalg.norm(side)
        up = np.cross(side, direction)
        turned = direction + tilt[0] * side + tilt[1] * up
        return np.asarray(turned / np.linalg.norm(turned), dtype=np.float64)


def create_gaze_source(config: SimulatedGazeConfig, context: AdapterContext) -> SimulatedGaze:
    """Registry factory for ``inputs.gaze.kind: simulated``: the eyes watch the state stream."""
    if context.observe_state is None:
        raise AdapterInitError("simulated", "the simulated gaze needs the state stream")
    gaze = SimulatedGaze(config)
    context.observe_state(gaze.observe)
    return gaze
