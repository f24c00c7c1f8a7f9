"""Study session configuration: the schedule of trials, the joystick gains offered, and the simulated people.

A session (``bodylink session start``) runs the paper's protocol for one participant: a
familiarisation in joystick mode where the participant picks a joystick gain among ``gains_m_s``,
then the trials of ``schedule`` in order, each the paper's trial of ``task`` (its sphere, tolerance
and dwell). The experimenter starts each trial (``bodylink session next``, a Zenoh command or a
button); on the loopback backend a simulated experimenter does it after ``simulated_rest_s``.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from common.config_base import StrictModel
from common.vocabulary import ControlMode

SessionMode = ControlMode
"""A trial's control mode: any of ``common.vocabulary.MODES`` (the paper's three, ``mixed``, ``bubble``)."""
PAPER_SCHEDULE: tuple[SessionMode, ...] = ("joystick", "body", "dual", "joystick", "body", "dual", "joystick")
"""The paper's seven trials: Joystick 1, Body 1, Dual 1, Joystick 2, Body 2, Dual 2, Joystick 3."""
SphereCenter = Literal["first_trial_arm", "each_trial_arm"]
BUTTON_LIMIT = 31  # a joystick reports at most 32 buttons


class SessionButtonsConfig(StrictModel):
    """Joystick buttons (0 first) that issue a session command when pressed; null: no button."""

    gain: int | None = Field(None, ge=0, le=BUTTON_LIMIT, description="familiarisation: the next gain")
    keep: int | None = Field(None, ge=0, le=BUTTON_LIMIT, description="familiarisation: keep this gain")
    next: int | None = Field(None, ge=0, le=BUTTON_LIMIT, description="rest: start the next trial")

    @model_validator(mode="after")
    def _distinct(self) -> SessionButtonsConfig:
        bound = {name: index for name, index in self.model_dump().items() if index is not None}
        if len(set(bound.values())) != len(bound):
            raise ValueError(f"session.buttons {bound} must use a different button for each command")
        return self


class SessionConfig(StrictModel):
    """The study session (``bodylink session``).

    Attributes:
        schedule: the trials' control modes, in order; a trial's name is its mode and its rank
            among the trials of that mode ("Body 2").
        gains_m_s: the joystick gains [m/s at full deflection] the participant chooses among during
            the familiarisation; the kept one serves the whole session.
        default_gain_index: the gain the familiarisation starts with (index into ``gains_m_s``).
        familiarisation: false: no familiarisation, the default gain serves the session.
        buttons: joystick buttons for ``gain``, ``keep`` and ``next``.
        sphere_center: ``first_trial_arm``: every trial's targets are centred on the effector
            position at the first arm of the session's first trial (every trial uses the same
            sphere, kept in the manifest across a resume); ``each_trial_arm``: centred on the
            effector at each trial's first arm.
        simulated_rest_s: the simulated experimenter starts the next trial this long after the rest
            began [s] (loopback backend, ``--clock sim``).
        simulated_familiarisation_s: how long the simulated participant practises before keeping a
            gain [s].
        simulated_gain_index: the gain the simulated participant keeps; null: a seeded choice
            (``simulated_operator.seed``).
        target_time_limit_s: a target shown this long without being validated is missed and the
            next one appears [s]; null (the default, the paper's): a target waits until it is reached.
    """

    schedule: tuple[SessionMode, ...] = Field(
        PAPER_SCHEDULE, min_length=1, max_length=50, description="the trials' modes, in order"
    )
    gains_m_s: tuple[float, ...] = Field(
        (0.1, 0.15, 0.2, 0.3, 0.4),
        min_length=1,
        max_length=10,
        description="joystick gains offered in the familiarisation [m/s at full deflection]",
    )
    default_gain_index: int = Field(2, ge=0, description="index of the gain the familiarisation starts with")
    familiarisation: bool = Field(True, description="false: no familiarisation, the default gain is kept")
    buttons: SessionButtonsConfig = Field(default_factory=SessionButtonsConfig)
    sphere_center: SphereCenter = Field("first_trial_arm", description="where the targets are centred")
    simulated_rest_s: float = Field(5.0, ge=0.0, le=600.0, description="simulated experimenter's rest [s]")
    simulated_familiarisation_s: float = Field(
        20.0, ge=0.5, le=600.0, description="simulated participant's practice before keeping a gain [s]"
    )
    simulated_gain_index: int | None = Field(
        None, ge=0, description="the gain the simulated participant keeps; null: a seeded choice"
    )
    target_time_limit_s: float | None = Field(
        None, gt=0.0, le=3600.0, description="a target not validated this long is missed [s]; null: no limit"
    )

    @model_validator(mode="after")
    def _gains_valid(self) -> SessionConfig:
        problems = []
        for gain in self.gains_m_s:
            # The joystick mapping's own bounds (inputs.joystick_mapping.gain_m_s).
            if not 0.0 < gain <= 0.5:
                problems.append(f"session.gains_m_s: {gain} is not in (0, 0.5] m/s")
        if len(set(self.gains_m_s)) != len(self.gains_m_s):
            problems.append(f"session.gains_m_s {list(self.gains_m_s)} lists a gain twice")
        count = len(self.gains_m_s)
        if self.default_gain_index >= count:
            problems.append(f"session.default_gain_index {self.default_gain_index} must be < {count}")
        if self.simulated_gain_index is not None and self.simulated_gain_index >= count:
            problems.append(f"session.simulated_gain_index {self.simulated_gain_index} must be < {count}")
        if problems:
            raise ValueError("; ".join(problems))
        return self
