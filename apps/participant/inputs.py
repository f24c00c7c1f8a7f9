"""The loopback input devices, both driven by one :class:`SimulatedOperator`.

The body source stands for the OptiTrack thorax marker, the joystick source for the SpaceMouse;
both are the same simulated person, who watches the daemon's state like a headset wearer.
"""

from __future__ import annotations

from adapters.base import AdapterInitError, JoystickSample, PoseSample
from adapters.loopback.config import SimulatedBodyConfig, SimulatedJoystickConfig
from adapters.registry import AdapterContext
from apps.participant.operator import SimulatedOperator
from apps.participant.traits import traits_of


class SimulatedBodySource:
    """Thorax marker of the simulated operator."""

    def __init__(self, operator: SimulatedOperator) -> None:
        self.operator = operator

    def open(self) -> None:
        return None

    def close(self) -> None:
        return None

    def latest(self, now_s: float) -> PoseSample | None:
        return self.operator.body_pose(now_s)

    def health(self, now_s: float) -> str | None:
        return None


class SimulatedJoystickSource:
    """The simulated operator's hand on a 3D joystick."""

    def __init__(self, operator: SimulatedOperator) -> None:
        self.operator = operator

    def open(self) -> None:
        return None

    def close(self) -> None:
        return None

    def latest(self, now_s: float) -> JoystickSample | None:
        return self.operator.joystick(now_s)

    def health(self, now_s: float) -> str | None:
        return None


def _operator(context: AdapterContext) -> SimulatedOperator:
    config, observe_state = context.config, context.observe_state
    if config is None or observe_state is None:
        raise AdapterInitError("simulated", "the simulated operator needs the config and the state stream")

    def make() -> SimulatedOperator:
        operator = SimulatedOperator(
            config.simulated_operator,
            config.inputs.joystick_mapping,
            context.submit_command,
            traits_of(config.simulated_operator),  # a campaign's participant; the defaults otherwise
            config.control.mixing,
            config.control.bubble,
            config.control.amplification,
        )
        observe_state(operator.observe)
        return operator

    return context.shared("simulated_operator", make)


def create_body_source(config: SimulatedBodyConfig, context: AdapterContext) -> SimulatedBodySource:
    """Registry factory for ``inputs.body.kind: simulated``."""
    return SimulatedBodySource(_operator(context))


def create_joystick_source(
    config: SimulatedJoystickConfig, context: AdapterContext
) -> SimulatedJoystickSource:
    """Registry factory for ``inputs.joystick.kind: simulated``."""
    return SimulatedJoystickSource(_operator(context))
