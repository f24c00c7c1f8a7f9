"""Simulated questionnaire answers of a campaign's participants (marked simulated everywhere).

Not a model of people's opinions: a plausible stand-in so that the questionnaire's statistics and
figure run end to end. Each answer is a mode's base value (below, after the paper's findings: body
mode the most physical, the arm most an "extension" in body mode, the global score about +1.8),
shifted by the participant's own traits, plus noise (normal, sigma 0.8), rounded and clipped to
[-3, 3]; seeded per participant (its own stream, apart from its behaviour's).

Traits used: a participant who does more of a dual reach with the body (``dual_body_share``) finds
dual mode more physical and more an extension of itself; a fast learner rates every mode a little
higher on control and intuitiveness.
"""

from __future__ import annotations

import numpy as np

from apps.analysis.questionnaire import MODES, Answers
from apps.campaign.population import SimulatedParticipant

ANSWER_STREAM = 17  # the questionnaire's own random stream of a participant
NOISE_SIGMA = 0.8
BASE_ANSWERS = {  # q1 physical, q2 cognitive, q3 control, q4 intuitive, q5 extension, q6 global
    "joystick": (-1.5, 0.0, 1.5, 1.5, 0.0, 1.8),
    "body": (1.5, 0.0, 1.3, 1.5, 1.2, 1.8),
    "dual": (0.0, 0.3, 1.5, 1.3, 0.6, 1.8),
}


def simulated_answers(participant: SimulatedParticipant, campaign_seed: int) -> list[Answers]:
    """One questionnaire per mode for ``participant``, marked simulated."""
    rng = np.random.default_rng([campaign_seed, participant.number, ANSWER_STREAM])
    share = participant.traits.dual_body_share
    learning = participant.traits.learning_per_trial
    out = []
    for mode in MODES:
        base = np.array(BASE_ANSWERS[mode])
        if mode == "dual":
            base[0] += 2.0 * (share - 0.75)
            base[4] += 2.0 * (share - 0.75)
        base[2:4] += 2.0 * learning
        values = np.clip(np.rint(base + rng.normal(0.0, NOISE_SIGMA, 6)), -3, 3).astype(int)
        a1, a2, a3, a4, a5, a6 = (int(v) for v in values)
        out.append(Answers(participant.participant, mode, (a1, a2, a3, a4, a5, a6), simulated=True))
    return out
