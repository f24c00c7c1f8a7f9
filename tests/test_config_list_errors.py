"""An unknown key inside an item of a list of sections names the keys allowed there."""

from __future__ import annotations

from typing import Any

import pytest

from daemon.config.loader import ConfigError, parse_config


@pytest.mark.parametrize(
    ("data", "expected"),
    [
        (
            {"safety": {"keep_out_boxes_in_world": [{"min_m": [0, 0, 0], "max_m": [1, 1, 1], "colour": 1}]}},
            "c.yaml: safety.keep_out_boxes_in_world.0.colour: unknown key (value 1); "
            "allowed here: max_m, min_m",
        ),
        (
            {"control": {"qp": {"arm_points": [{"frame": "forearm_link", "radius": 0.1}]}}},
            "c.yaml: control.qp.arm_points.0.radius: unknown key (value 0.1); allowed here: frame, radius_m",
        ),
    ],
)
def test_an_unknown_key_in_a_list_item_names_what_is_allowed(data: dict[str, Any], expected: str) -> None:
    with pytest.raises(ConfigError) as raised:
        parse_config(data, "c.yaml")
    assert expected in str(raised.value).splitlines()
