"""How every benchmark script prints its figures: one JSON object with ``--json`` (what ``make bench``
runs and the README and the issues quote), else one figure a line, names aligned."""

from __future__ import annotations

import json
from collections.abc import Mapping


def print_figures(figures: Mapping[str, object], as_json: bool) -> None:
    """Print ``figures`` (name -> value) as one JSON object, or one ``name  value`` line each."""
    if as_json:
        print(json.dumps(figures))
        return
    width = max((len(name) for name in figures), default=0)
    for name, value in figures.items():
        print(f"{name:<{width}}  {value}")
