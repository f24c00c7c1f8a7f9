"""The config: the shipped ``config.yaml`` is the defaults, and every bad config fails loudly.

A bad config must stop both ``bodylink run`` and ``bodylink check-config`` with exit status 2 and
a message that names the file, the key path, the value found and what is allowed.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from apps.cli import EXIT_CONFIG, main
from daemon.config import Config, ConfigError, load_config
from daemon.config.loader import parse_config

REPO = Path(__file__).resolve().parents[1]
SHIPPED_CONFIG = REPO / "config.yaml"
BODYLINK = Path(sys.executable).parent / "bodylink"

# name -> (file contents, fragments the error message must contain besides the file name)
BAD_CONFIGS: dict[str, tuple[str, list[str]]] = {
    "unknown_top_level_key": (
        "colour: blue\n",
        [
            "colour: unknown key",
            "'blue'",
            "allowed here: calibrations, control, inputs, loop, record, robot, safety",
        ],
    ),
    "unknown_nested_key": (
        "loop:\n  rat_hz: 100\n",
        ["loop.rat_hz: unknown key", "100", "allowed here: max_dt_s, rate_hz, spin_s"],
    ),
    "unknown_key_in_robot_adapter": (
        "robot:\n  adapter:\n    kind: fake\n    lagg_s: 0.1\n",
        ["robot.adapter.lagg_s: unknown key", "0.1", "allowed here: kind, lag_s, latency_s"],
    ),
    "unknown_key_in_body_adapter": (
        "inputs:\n  body:\n    kind: natnet\n    rigid_body_name: thorax\n    server_adress: 10.0.0.2\n",
        ["inputs.body.server_adress: unknown key", "'10.0.0.2'", "server_address"],
    ),
    "wrong_type_scalar": (
        "loop:\n  rate_hz: fast\n",
        ["loop.rate_hz = 'fast'", "must be a valid number"],
    ),
    "wrong_type_section": (
        "loop: 5\n",
        ["loop = 5", "must be a mapping of keys"],
    ),
    "wrong_type_list_item": (
        "zenoh:\n  listen: [5]\n",
        ["zenoh.listen.0 = 5", "must be a valid string"],
    ),
    "out_of_range_below": (
        "loop:\n  rate_hz: 5\n",
        ["loop.rate_hz = 5", "must be greater than or equal to 10"],
    ),
    "out_of_range_above": (
        "task:\n  sphere_targets: 500\n",
        ["task.sphere_targets = 500", "must be less than or equal to 200"],
    ),
    "out_of_range_exclusive": (
        "control:\n  gain_per_s: 0\n",
        ["control.gain_per_s = 0", "must be greater than 0"],
    ),
    "out_of_range_nan": (
        "control:\n  gain_per_s: .nan\n",
        ["control.gain_per_s = nan", "must be"],
    ),
    "bad_enum_mode": (
        "control:\n  mode: telepathy\n",
        ["control.mode = 'telepathy'", "must be 'joystick', 'body', 'dual', 'mixed' or 'bubble'"],
    ),
    "bad_enum_robot_model": (
        "robot:\n  model: gen4\n",
        ["robot.model = 'gen4'", "must be 'gen3' or 'jaco2'"],
    ),
    "bad_adapter_kind": (
        "robot:\n  adapter:\n    kind: ufo\n",
        ["robot.adapter", "'ufo'", "'fake', 'kortex'"],
    ),
    "bad_axes": (
        "inputs:\n  joystick_mapping:\n    axes_in_world: ['+x', '+x', '+z']\n",
        ["inputs.joystick_mapping.axes_in_world", "'+x', '+x', '+z'", "must name each of x, y and z once"],
    ),
    "bad_endpoint": (
        "zenoh:\n  listen: [localhost]\n",
        ["zenoh.listen = ['localhost']", "is not a Zenoh endpoint like tcp/127.0.0.1:7447"],
    ),
    "yaml_syntax_error": (
        "control:\n  mode: dual\n   gain_per_s: 0.5\n",
        ["YAML syntax error at line 3, column 14", "mapping values are not allowed here"],
    ),
    "yaml_tab": (
        "loop:\n  rate_hz: 200\n\tspin_s: 0\n",
        ["YAML syntax error at line 3, column 1", "'\\t'"],
    ),
    "duplicate_key": (
        "loop:\n  rate_hz: 100\n  rate_hz: 200\n",
        ["line 3, column 3", "duplicate key 'rate_hz'"],
    ),
    "duplicate_section": (
        "loop:\n  rate_hz: 100\ncontrol:\n  mode: body\nloop:\n  spin_s: 0\n",
        ["line 5, column 1", "duplicate key 'loop'"],
    ),
    "top_level_list": (
        "- loop\n- control\n",
        ["(top level) = ['loop', 'control']", "must be a mapping of sections"],
    ),
    "top_level_scalar": (
        "just some text\n",
        ["(top level) = 'just some text'", "must be a mapping of sections"],
    ),
}


def write(tmp_path: Path, text: str, name: str = "bad.yaml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


# --- the shipped config ---------------------------------------------------------------------------


def test_shipped_config_equals_the_builtin_defaults() -> None:
    assert load_config(SHIPPED_CONFIG) == Config()
    assert load_config(None) == Config()


def test_shipped_config_spells_out_every_key() -> None:
    """Not just equal: every key and value of the defaults is written in the file."""
    data = yaml.safe_load(SHIPPED_CONFIG.read_text(encoding="utf-8"))
    assert data == Config().model_dump(mode="json")


def test_check_config_prints_the_effective_config(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = write(tmp_path, "loop:\n  rate_hz: 100\ncontrol:\n  mode: body\n", "ok.yaml")

    assert main(["check-config", "--config", str(path)]) == 0

    out = capsys.readouterr().out
    printed = parse_config(yaml.safe_load(out), "<stdout>")
    expected = Config().model_copy(
        update={
            "loop": Config().loop.model_copy(update={"rate_hz": 100.0}),
            "control": Config().control.model_copy(update={"mode": "body"}),
        }
    )
    assert printed == expected
    # Effective: the defaults not in the file are printed too.
    assert "gain_per_s: 0.5" in out and "rate_hz: 100.0" in out


def test_check_config_without_a_file_prints_the_defaults(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["check-config"]) == 0
    assert yaml.safe_load(capsys.readouterr().out) == Config().model_dump(mode="json")


def test_an_empty_file_is_the_defaults(tmp_path: Path) -> None:
    assert load_config(write(tmp_path, "# nothing set\n", "empty.yaml")) == Config()


# --- bad configs ----------------------------------------------------------------------------------


@pytest.mark.parametrize("command", ["check-config", "run"])
@pytest.mark.parametrize("case", sorted(BAD_CONFIGS))
def test_bad_config_exits_non_zero_with_a_precise_message(
    case: str, command: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    text, fragments = BAD_CONFIGS[case]
    path = write(tmp_path, text)
    extra = ["--clock", "sim", "--duration", "0.1"] if command == "run" else []

    assert main([command, "--config", str(path), *extra]) == EXIT_CONFIG

    captured = capsys.readouterr()
    assert captured.out == "", "nothing is printed (or run) on stdout for a bad config"
    assert f"{path}: " in captured.err, "the message names the file"
    for fragment in fragments:
        assert fragment in captured.err


@pytest.mark.parametrize("command", ["check-config", "run"])
def test_missing_file_exits_non_zero_naming_it(
    command: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "no_such.yaml"
    assert main([command, "--config", str(path)]) == EXIT_CONFIG
    err = capsys.readouterr().err
    assert f"{path}: cannot read the file" in err and "No such file" in err


def test_a_directory_is_not_a_config(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["check-config", "--config", str(tmp_path)]) == EXIT_CONFIG
    assert f"{tmp_path}: cannot read the file" in capsys.readouterr().err


def test_every_problem_of_a_file_is_reported_at_once(tmp_path: Path) -> None:
    path = write(tmp_path, "loop:\n  rate_hz: 5\ncontrol:\n  mode: telepathy\n  gian_per_s: 1\n")
    with pytest.raises(ConfigError) as error:
        load_config(path)
    assert error.value.source == str(path)
    assert len(error.value.problems) == 3
    assert all(str(error.value).splitlines()[i].startswith(f"{path}: ") for i in range(3))


@pytest.mark.realtime  # a child process
@pytest.mark.slow
def test_installed_console_script_rejects_a_bad_config(tmp_path: Path) -> None:
    path = write(tmp_path, "control:\n  mode: telepathy\n")
    completed = subprocess.run(
        [str(BODYLINK), "check-config", "--config", str(path)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert completed.returncode == EXIT_CONFIG
    assert completed.stdout == ""
    expected = f"{path}: control.mode = 'telepathy': must be 'joystick', 'body', 'dual', 'mixed' or 'bubble'"
    assert expected in completed.stderr


# --- strictness: no coercion, no non-finite numbers, adapter kinds listed ----------------------------


@pytest.mark.parametrize(
    "text",
    ["task:\n  enabled: 'yes'\n", "control:\n  damping: true\n", "loop:\n  rate_hz: '200'\n"],
    ids=["string_for_bool", "bool_for_float", "string_for_float"],
)
def test_a_coercible_wrong_type_is_rejected(text: str, tmp_path: Path) -> None:
    with pytest.raises(ConfigError):
        load_config(write(tmp_path, text))


def test_a_non_finite_start_pose_is_rejected(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="start_joint_positions_deg"):
        load_config(write(tmp_path, "robot:\n  start_joint_positions_deg: [.nan, 0, 0, 0, 0, 0, 0]\n"))


def test_a_missing_adapter_kind_names_the_allowed_kinds(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="'fake', 'kortex'"):
        load_config(write(tmp_path, "robot:\n  adapter:\n    lag_s: 0.1\n"))


LAB_CONFIG = REPO / "config.lab.yaml"


def test_the_lab_config_is_valid_and_opens_zenoh_only_with_authentication() -> None:
    config = load_config(LAB_CONFIG)
    assert config.robot.adapter.kind == "kortex" and config.inputs.body.kind == "natnet"
    assert any(not endpoint.startswith("tcp/127.") for endpoint in config.zenoh.listen)
    security = config.zenoh.security
    assert security.dictionary_file and security.access_control.enabled
    # The same file without its security section is refused: it would expose the arm to the network.
    data = yaml.safe_load(LAB_CONFIG.read_text(encoding="utf-8"))
    del data["zenoh"]["security"]
    with pytest.raises(ConfigError, match=r"zenoh\.listen"):
        parse_config(data, "lab-without-security.yaml")


def test_the_lab_config_names_every_missing_piece_on_a_machine_without_the_lab(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert main(["run", "--config", str(LAB_CONFIG), "--duration", "1"]) == 1
    err = capsys.readouterr().err
    for slot in ("body (natnet)", "joystick (spacemouse)", "robot (kortex)"):
        assert slot in err, err


def test_relative_file_paths_are_relative_to_the_config_file(tmp_path: Path) -> None:
    """systemd starts the daemon in /: a secret next to the config must still be found."""
    folder = tmp_path / "etc"
    folder.mkdir()
    path = write(
        folder,
        "zenoh:\n  security:\n    user: bodylink\n    password_file: zenoh.password\n"
        "    dictionary_file: /etc/bodylink/users.txt\n"
        "record:\n  path: runs/session-{start}.mcap\n",
        "daemon.yaml",
    )
    config = load_config(path)
    assert config.zenoh.security.password_file == str((folder / "zenoh.password").resolve())
    assert config.zenoh.security.dictionary_file == "/etc/bodylink/users.txt"  # absolute: as written
    assert config.record.path == str((folder / "runs/session-{start}.mcap").resolve())
    assert load_config(None).record.path is None
