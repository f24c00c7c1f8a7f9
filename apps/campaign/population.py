"""The simulated participants of a campaign: each one drawn from its own seed, all different.

A participant is the loopback backend's simulated operator (:mod:`apps.participant.operator`) with
its parameters drawn per participant from the ranges below (uniform), from the generator
``numpy.random.default_rng([campaign seed, participant number])``, so a participant is the same
whatever the number of participants or jobs. The config keys are ``simulated_operator``'s (and
``session.simulated_gain_index``); the two traits are :class:`apps.participant.traits.ParticipantTraits`.

============================================  ===============  ===========================================
parameter                                     range            what it changes
============================================  ===============  ===========================================
reaction time, fastest [s]                    0.20 ... 0.40    delay before reacting to a new target:
reaction time, spread [s]                     0.05 ... 0.30      uniform in [fastest, fastest + spread]
visual delay [s]                              0.07 ... 0.15    the visuomotor delay of what it sees
body gain [1/s]                               2.5 ... 5.5      how briskly the body corrects
body angular speed limit [rad/s]              0.5 ... 1.1      the fastest it turns or leans
body step speed limit [m/s]                   0.15 ... 0.35    the fastest it steps
joystick full deflection at an error of [m]   0.03 ... 0.08    how hard the hand pushes for an error
sway [rad] / sway [m]                         0.001 ... 0.006  quiet-standing sway, rotation and
                                              0.001 ... 0.004    translation
gain choice                                   0 ... 4          the familiarisation's gain kept (index)
dual-mode body share                          0.55 ... 1.0     how much of a dual reach the body does
learning per trial                            0.0 ... 0.25     per repeated trial of a mode: faster
                                                                 reactions, brisker body, more body
============================================  ===============  ===========================================
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from apps.participant.traits import ParticipantTraits

PARAMETER_RANGES: dict[str, tuple[float, float]] = {
    "reaction_fastest_s": (0.20, 0.40),
    "reaction_spread_s": (0.05, 0.30),
    "visual_delay_s": (0.07, 0.15),
    "body_gain_per_s": (2.5, 5.5),
    "body_angular_speed_limit_rad_s": (0.5, 1.1),
    "body_step_speed_limit_m_s": (0.15, 0.35),
    "joystick_full_deflection_error_m": (0.03, 0.08),
    "sway_rad": (0.001, 0.006),
    "sway_m": (0.001, 0.004),
    "dual_body_share": (0.55, 1.0),
    "learning_per_trial": (0.0, 0.25),
}
GAIN_CHOICES = 5  # the default session.gains_m_s has five


@dataclass(frozen=True, slots=True)
class SimulatedParticipant:
    """One drawn participant: its name, its operator seed, its parameters and traits."""

    participant: str
    number: int
    seed: int
    parameters: dict[str, float]
    gain_index: int
    traits: ParticipantTraits

    def config_overrides(self) -> dict[str, Any]:
        """The config sections this participant sets (merged over the campaign's base config)."""
        p = self.parameters
        low = round(p["reaction_fastest_s"], 4)
        return {
            "simulated_operator": {
                "seed": self.seed,
                "reaction_time_s": [low, round(low + p["reaction_spread_s"], 4)],
                "visual_delay_s": round(p["visual_delay_s"], 4),
                "body_gain_per_s": round(p["body_gain_per_s"], 4),
                "body_angular_speed_limit_rad_s": round(p["body_angular_speed_limit_rad_s"], 4),
                "body_step_speed_limit_m_s": round(p["body_step_speed_limit_m_s"], 4),
                "joystick_full_deflection_error_m": round(p["joystick_full_deflection_error_m"], 4),
                "sway_rad": round(p["sway_rad"], 5),
                "sway_m": round(p["sway_m"], 5),
                "dual_body_share": self.traits.dual_body_share,
                "learning_per_trial": self.traits.learning_per_trial,
            },
            "session": {"simulated_gain_index": self.gain_index},
        }

    def row(self) -> dict[str, object]:
        """The participant as a row of ``participants.csv``."""
        return {
            "participant": self.participant,
            "seed": self.seed,
            **{name: round(value, 5) for name, value in self.parameters.items()},
            "gain_index": self.gain_index,
            "simulated": "yes",
        }


def draw_participant(campaign_seed: int, number: int) -> SimulatedParticipant:
    """Participant ``number`` (1-based) of the campaign seeded ``campaign_seed``."""
    rng = np.random.default_rng([campaign_seed, number])
    parameters = {name: float(rng.uniform(low, high)) for name, (low, high) in PARAMETER_RANGES.items()}
    gain_index = int(rng.integers(GAIN_CHOICES))
    seed = int(rng.integers(2**31))
    traits = ParticipantTraits(
        dual_body_share=round(parameters["dual_body_share"], 5),
        learning_per_trial=round(parameters["learning_per_trial"], 5),
    )
    return SimulatedParticipant(f"SIM{number:02d}", number, seed, parameters, gain_index, traits)


def draw_population(count: int, campaign_seed: int) -> list[SimulatedParticipant]:
    """``count`` participants, SIM01 to SIMnn."""
    return [draw_participant(campaign_seed, number) for number in range(1, count + 1)]
