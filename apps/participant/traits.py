"""What makes one simulated participant differ from another, beyond ``simulated_operator``'s config.

The config section (:class:`adapters.loopback.config.SimulatedOperatorConfig`) already holds the
reaction time, the visual delay, the body's gain and speeds and the sway; the session section holds
the gain chosen in the familiarisation. Two traits of the paper's participants have no config key:

- **dual-mode preference**: how much of a reach the participant does with the body before the
  joystick takes over, in dual mode (the paper measured 72 to 86 % body in median);
- **learning**: how much faster and more body-minded the participant gets from one trial of a mode
  to the next (the paper saw lower times in the second trial of each mode, and more body in Dual 2).

Their values are keys of ``simulated_operator`` (``dual_body_share``, ``learning_per_trial``), so a
participant's config (a campaign writes one per participant) and every recording of it hold them,
and a resumed session is the same participant; the loopback inputs build the traits from the config
(:func:`traits_of`) and hand them to the operator. The defaults (:data:`DEFAULT_TRAITS`) leave the
operator exactly as it was without them: every scale is 1.0 and the dual-mode body share 1.0 takes
the old code path, so a default run is the same bit for bit.
"""

from __future__ import annotations

from dataclasses import dataclass

from adapters.loopback.config import SimulatedOperatorConfig


@dataclass(frozen=True, slots=True)
class ParticipantTraits:
    """Attributes:
    dual_body_share: in dual mode, the fraction of each reach the body aims for before the joystick
        corrects the rest, and the weight of its corrections after (1.0: all of it, as before).
    learning_per_trial: per repeated trial of a mode, the relative drop of the reaction time and
        rise of the body's gain, and the share of the remaining joystick use that turns to body
        use (0.0: no learning).
    """

    dual_body_share: float = 1.0
    learning_per_trial: float = 0.0

    def __post_init__(self) -> None:
        if not 0.0 < self.dual_body_share <= 1.0:
            raise ValueError(f"dual_body_share {self.dual_body_share} must be in (0, 1]")
        if not 0.0 <= self.learning_per_trial < 1.0:
            raise ValueError(f"learning_per_trial {self.learning_per_trial} must be in [0, 1)")

    def reaction_scale(self, rank: int) -> float:
        """Factor on the drawn reaction time in the ``rank``-th trial of a mode (1-based)."""
        return (1.0 - self.learning_per_trial) ** (rank - 1)

    def body_gain_scale(self, rank: int) -> float:
        """Factor on ``body_gain_per_s`` in the ``rank``-th trial of a mode (1-based)."""
        return 1.0 + self.learning_per_trial * (rank - 1)

    def body_share(self, rank: int) -> float:
        """The dual-mode body share in the ``rank``-th dual trial: the joystick's part shrinks."""
        return 1.0 - (1.0 - self.dual_body_share) * (1.0 - self.learning_per_trial) ** (rank - 1)


DEFAULT_TRAITS = ParticipantTraits()



def traits_of(config: SimulatedOperatorConfig) -> ParticipantTraits:
    """The traits ``simulated_operator`` sets."""
    return ParticipantTraits(config.dual_body_share, config.learning_per_trial)


def trial_rank(trial_name: str | None) -> int:
    """The rank of a trial among its mode's trials from its name ("Body 2" -> 2); 1 if it has none."""
    if not trial_name:
        return 1
    last = trial_name.rsplit(" ", 1)[-1]
    return int(last) if last.isdigit() and int(last) >= 1 else 1
