"""The questionnaire file: the paper's six questions per mode, answered from -3 to 3, per participant.

The file is CSV (UTF-8), one row per participant and mode, with this header::

    participant,mode,q1,q2,q3,q4,q5,q6,simulated
    P01,joystick,-2,1,2,2,0,2,no
    P01,body,2,0,2,2,1,2,no

- ``participant``: as in the session (``bodylink session start --participant``);
- ``mode``: ``joystick``, ``body`` or ``dual`` (one questionnaire per mode);
- ``q1`` ... ``q6``: integers from -3 (very little) to 3 (very much), the paper's questions
  (:data:`QUESTIONS`; a high answer to 1 and 2 is a load, to 3 to 6 a quality);
- ``simulated`` (optional column): ``yes`` for answers a simulated participant gave, ``no`` (or
  empty) for a person's; the report says which.

Blank lines and lines starting with ``#`` are skipped. Anything else wrong is a
:class:`QuestionnaireError` naming the file, the line and the field.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

from common.errors import BodylinkError

QUESTIONS = (
    "To what extent has the task required a physical effort?",
    "To what extent has the task required a cognitive effort?",
    "How much did you feel in the control of the robotic arm?",
    "How intuitive was it to control the robotic arm?",
    "To what extent have you felt that the robot was an extension of yourself?",
    "Which global score would you rate this experiment?",
)
MODES = ("joystick", "body", "dual")
COLUMNS = ("participant", "mode", "q1", "q2", "q3", "q4", "q5", "q6")
OPTIONAL = ("simulated",)
ANSWER_RANGE = (-3, 3)


class QuestionnaireError(BodylinkError, ValueError):
    """A questionnaire file that does not follow the format: ``FILE:LINE: field ...: what is wrong``."""


@dataclass(frozen=True, slots=True)
class Answers:
    """One participant's questionnaire for one mode: ``answers[k]`` is question k + 1's answer."""

    participant: str
    mode: str
    answers: tuple[int, int, int, int, int, int]
    simulated: bool


def read_questionnaires(path: str | Path) -> list[Answers]:
    """Read and validate a questionnaire file.

    Raises:
        QuestionnaireError: a missing file, a wrong header, or a bad field (named with its line).
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as error:
        raise QuestionnaireError(f"{path}: cannot be read: {error.strerror or error}") from None
    lines = [(number, line) for number, line in enumerate(text.splitlines(), 1)]
    lines = [(number, line) for number, line in lines if line.strip() and not line.lstrip().startswith("#")]
    if not lines:
        raise QuestionnaireError(f"{path}: empty: the header {','.join(COLUMNS)} is missing")
    header_line, header_text = lines[0]
    header = [name.strip() for name in next(csv.reader([header_text]))]
    allowed = (*COLUMNS, *OPTIONAL)
    for name in header:
        if name not in allowed:
            raise QuestionnaireError(
                f"{path}:{header_line}: unknown column {name!r} (allowed: {', '.join(allowed)})"
            )
    missing = [name for name in COLUMNS if name not in header]
    if missing:
        raise QuestionnaireError(f"{path}:{header_line}: missing column(s) {', '.join(missing)}")
    seen: dict[tuple[str, str], int] = {}
    out = []
    for number, line in lines[1:]:
        cells = [cell.strip() for cell in next(csv.reader([line]))]
        if len(cells) != len(header):
            raise QuestionnaireError(
                f"{path}:{number}: {len(cells)} fields, the header has {len(header)} ({','.join(header)})"
            )
        row = dict(zip(header, cells, strict=True))
        out.append(_answers(path, number, row))
        key = (out[-1].participant, out[-1].mode)
        if key in seen:
            raise QuestionnaireError(
                f"{path}:{number}: field participant/mode: {key[0]} answered {key[1]} already "
                f"on line {seen[key]}"
            )
        seen[key] = number
    return out


def _answers(path: Path, number: int, row: dict[str, str]) -> Answers:
    def bad(field: str, value: str, allowed: str) -> QuestionnaireError:
        return QuestionnaireError(f"{path}:{number}: field {field} = {value!r}: {allowed}")

    participant = row["participant"]
    if not participant:
        raise bad("participant", participant, "must not be empty")
    mode = row["mode"]
    if mode not in MODES:
        raise bad("mode", mode, f"must be one of {', '.join(MODES)}")
    low, high = ANSWER_RANGE
    values = []
    for k in range(1, 7):
        field, value = f"q{k}", row[f"q{k}"]
        try:
            answer = int(value)
        except ValueError:
            raise bad(field, value, f"must be an integer from {low} to {high}") from None
        if not low <= answer <= high:
            raise bad(field, value, f"must be an integer from {low} to {high}")
        values.append(answer)
    flag = row.get("simulated", "").lower()
    if flag not in ("", "yes", "no"):
        raise bad("simulated", row.get("simulated", ""), "must be yes, no or empty")
    a1, a2, a3, a4, a5, a6 = values
    return Answers(participant, mode, (a1, a2, a3, a4, a5, a6), flag == "yes")


def write_questionnaires(path: str | Path, answers: list[Answers]) -> Path:
    """Write answers in the format :func:`read_questionnaires` reads."""
    path = Path(path)
    with path.open("w", newline="", encoding="utf-8") as stream:
        writer = csv.writer(stream)
        writer.writerow((*COLUMNS, *OPTIONAL))
        for entry in answers:
            writer.writerow(
                (entry.participant, entry.mode, *entry.answers, "yes" if entry.simulated else "no")
            )
    return path
