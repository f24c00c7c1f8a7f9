"""sd_notify over a real AF_UNIX datagram socket, and the shipped systemd unit."""

from __future__ import annotations

import logging
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

from daemon.report.systemd import SystemdNotifier

SCRIPTS = Path(__file__).resolve().parent.parent / "scripts"
UNIT = SCRIPTS / "bodylink.service"


class Receiver:
    """The service manager's end: a bound datagram socket."""

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock

    def messages(self) -> list[bytes]:
        """Everything queued so far."""
        received = []
        self.sock.setblocking(False)
        try:
            while True:
                received.append(self.sock.recv(4096))
        except BlockingIOError:
            pass
        return received


@pytest.fixture
def receiver_path() -> Iterator[tuple[Receiver, str]]:
    # A short directory of its own: AF_UNIX paths are limited to 108 bytes.
    with tempfile.TemporaryDirectory(prefix="sdn") as directory:
        path = os.path.join(directory, "notify.sock")
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        sock.bind(path)
        try:
            yield Receiver(sock), path
        finally:
            sock.close()


def test_no_notify_socket_means_no_ops() -> None:
    notifier = SystemdNotifier.from_environment({})
    assert not notifier.enabled and notifier.watchdog_interval_s is None
    assert not notifier.ready() and not notifier.status("x") and not notifier.stopping()
    assert not notifier.watchdog(0.0)
    assert notifier.sent == 0 and notifier.errors == 0


def test_messages_reach_the_socket(receiver_path: tuple[Receiver, str]) -> None:
    receiver, path = receiver_path
    notifier = SystemdNotifier.from_environment({"NOTIFY_SOCKET": path})
    assert notifier.enabled and notifier.watchdog_interval_s is None
    assert notifier.ready()
    assert notifier.status("disarmed\nwaiting for inputs")  # one line: a newline starts a new key
    assert notifier.stopping("controlled stop")
    assert not notifier.watchdog(0.0)  # no WatchdogSec=
    notifier.close()
    assert receiver.messages() == [
        b"READY=1",
        b"STATUS=disarmed waiting for inputs",
        b"STOPPING=1\nSTATUS=controlled stop",
    ]
    assert notifier.sent == 3 and notifier.errors == 0


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="abstract AF_UNIX sockets are Linux-only")
def test_abstract_socket() -> None:
    name = f"bodylink-test-{uuid.uuid4().hex}"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind("\0" + name)
    try:
        with SystemdNotifier.from_environment({"NOTIFY_SOCKET": "@" + name}) as notifier:
            assert notifier.ready("up")
        sock.settimeout(1.0)
        assert sock.recv(4096) == b"READY=1\nSTATUS=up"
    finally:
        sock.close()


def test_watchdog_pings_at_most_every_half_interval(receiver_path: tuple[Receiver, str]) -> None:
    receiver, path = receiver_path
    notifier = SystemdNotifier.from_environment(
        {"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "1000000", "WATCHDOG_PID": str(os.getpid())}
    )
    assert notifier.watchdog_interval_s == pytest.approx(1.0)
    # A 200 Hz loop calling it every tick on a fake time line, for 2.1 s.
    with notifier:
        sent_at_s = [tick * 0.005 for tick in range(421) if notifier.watchdog(tick * 0.005)]
    assert sent_at_s == pytest.approx([0.0, 0.5, 1.0, 1.5, 2.0])
    assert receiver.messages() == [b"WATCHDOG=1"] * 5


@pytest.mark.parametrize(
    ("environment", "interval_s"),
    [
        ({"WATCHDOG_USEC": "250000"}, 0.25),  # no WATCHDOG_PID: the pings are ours
        ({"WATCHDOG_USEC": "250000", "WATCHDOG_PID": "1"}, None),  # another process's watchdog
        ({"WATCHDOG_USEC": "not-a-number"}, None),
        ({"WATCHDOG_USEC": "0"}, None),
        ({}, None),
    ],
)
def test_watchdog_interval(environment: dict[str, str], interval_s: float | None) -> None:
    notifier = SystemdNotifier.from_environment({"NOTIFY_SOCKET": "@unused", **environment})
    assert notifier.watchdog_interval_s == interval_s
    if interval_s is None:
        assert not notifier.watchdog(0.0)


def test_unsupported_socket_kind_disables() -> None:
    notifier = SystemdNotifier.from_environment({"NOTIFY_SOCKET": "vsock:2:1234"})
    assert not notifier.enabled and not notifier.ready()


def test_send_errors_are_counted_and_logged_once(caplog: pytest.LogCaptureFixture) -> None:
    with tempfile.TemporaryDirectory(prefix="sdn") as directory:
        notifier = SystemdNotifier.from_environment({"NOTIFY_SOCKET": os.path.join(directory, "absent.sock")})
        with caplog.at_level(logging.WARNING, logger="bodylink.systemd"):
            results = [notifier.ready(), notifier.status("a"), notifier.stopping()]
    assert results == [False, False, False]
    assert notifier.errors == 3 and notifier.sent == 0
    assert len([record for record in caplog.records if record.name == "bodylink.systemd"]) == 1


@pytest.mark.realtime  # a bound in wall time
def test_a_full_receive_queue_never_blocks(receiver_path: tuple[Receiver, str]) -> None:
    receiver, path = receiver_path
    notifier = SystemdNotifier.from_environment({"NOTIFY_SOCKET": path})
    started_s = time.monotonic()
    with notifier:
        for k in range(2000):  # nobody reads: the queue fills (a few hundred datagrams at most)
            notifier.status(f"tick {k}")
    assert time.monotonic() - started_s < 2.0
    assert notifier.errors > 0 and notifier.sent > 0
    assert len(receiver.messages()) == notifier.sent


# -- the unit file -----------------------------------------------------------------------------


def _parse_unit(text: str) -> dict[str, dict[str, list[str]]]:
    """Sections -> keys -> values in order (systemd allows repeated keys, configparser does not)."""
    sections: dict[str, dict[str, list[str]]] = {}
    current: dict[str, list[str]] | None = None
    for raw in text.splitlines():
        line = raw.strip()
        if not line or line.startswith(("#", ";")):
            continue
        if line.startswith("[") and line.endswith("]"):
            current = sections.setdefault(line[1:-1], {})
            continue
        assert current is not None, f"key outside a section: {line!r}"
        key, separator, value = line.partition("=")
        assert separator, f"not a key=value line: {line!r}"
        current.setdefault(key.strip(), []).append(value.strip())
    return sections


def _paragraphs(text: str) -> list[list[str]]:
    paragraphs: list[list[str]] = [[]]
    for raw in text.splitlines():
        if raw.strip():
            paragraphs[-1].append(raw.strip())
        elif paragraphs[-1]:
            paragraphs.append([])
    return [paragraph for paragraph in paragraphs if paragraph]


def test_unit_has_the_required_settings() -> None:
    unit = _parse_unit(UNIT.read_text())
    required = {
        "Unit": {"StartLimitIntervalSec": "60s", "StartLimitBurst": "3"},
        "Service": {
            "Type": "notify",
            "NotifyAccess": "main",
            "ExecStart": "/opt/bodylink/.venv/bin/bodylink run --config /etc/bodylink/config.yaml",
            "WatchdogSec": "1s",
            "Restart": "on-failure",
            "RestartSec": "2s",
            "TimeoutStopSec": "5s",
            "KillMode": "mixed",
            "KillSignal": "SIGTERM",
            "User": "bodylink",
            "Group": "bodylink",
            "SupplementaryGroups": "plugdev",
            "NoNewPrivileges": "yes",
            "ProtectSystem": "strict",
            "ReadWritePaths": "/var/lib/bodylink",
            "PrivateTmp": "yes",
            "ProtectHome": "yes",
            "StandardOutput": "journal",
            "StandardError": "journal",
        },
        "Install": {"WantedBy": "multi-user.target"},
    }
    for section, keys in required.items():
        for key, value in keys.items():
            assert unit[section].get(key) == [value], f"[{section}] {key}"
    assert unit["Unit"]["Description"] and unit["Unit"]["Documentation"]


def test_unit_keeps_the_device_and_the_network_reachable() -> None:
    service = _parse_unit(UNIT.read_text())["Service"]
    # Each of these restricts /dev (the SpaceMouse's hidraw node) or cuts the network off.
    for key in ("PrivateDevices", "DevicePolicy", "DeviceAllow", "ProtectClock"):
        assert key not in service, key
    for key in ("PrivateNetwork", "IPAddressDeny"):
        assert key not in service, key
    families = service["RestrictAddressFamilies"][0].split()
    assert {"AF_UNIX", "AF_INET", "AF_INET6"} <= set(families)
    # Real-time scheduling is on (the loop spins only loop.spin_s a tick), below the kernel's IRQ threads.
    assert service["CPUSchedulingPolicy"] == ["fifo"]
    assert 1 <= int(service["CPUSchedulingPriority"][0]) < 50
    assert "RestrictRealtime" not in service


def test_unit_group_matches_the_udev_rule() -> None:
    rule = (SCRIPTS / "99-spacemouse.rules").read_text()
    assert 'GROUP="plugdev"' in rule
    assert _parse_unit(UNIT.read_text())["Service"]["SupplementaryGroups"] == ["plugdev"]


def test_safety_relevant_lines_are_explained() -> None:
    safety_keys = (
        "Type=", "NotifyAccess=", "WatchdogSec=", "Restart=", "StartLimitBurst=", "StartLimitIntervalSec=",
        "TimeoutStopSec=", "KillMode=", "KillSignal=", "SupplementaryGroups=", "CPUSchedulingPolicy=",
    )  # fmt: skip
    for key in safety_keys:
        paragraph = next(p for p in _paragraphs(UNIT.read_text()) if any(line.startswith(key) for line in p))
        assert any(line.startswith("# ") for line in paragraph), f"{key} has no comment"


@pytest.mark.realtime  # a child process
def test_systemd_analyze_verify(tmp_path: Path) -> None:
    analyze = shutil.which("systemd-analyze")
    if analyze is None:
        pytest.skip("systemd-analyze is not on PATH (Debian: apt-get install systemd)")
    # The real ExecStart is not installed here: verify checks that the binary exists.
    text = "\n".join(
        f"ExecStart={sys.executable} -c pass" if line.startswith("ExecStart=") else line
        for line in UNIT.read_text().splitlines()
    )
    copy = tmp_path / "bodylink.service"
    copy.write_text(text + "\n")
    command = [analyze, "verify", "--man=no", "--recursive-errors=no", str(copy)]
    result = subprocess.run(command, capture_output=True, text=True, timeout=60, check=False)
    if "recursive-errors" in result.stderr and result.returncode != 0:  # systemd < 250
        command.remove("--recursive-errors=no")
        result = subprocess.run(command, capture_output=True, text=True, timeout=60, check=False)
    ours = [line for line in (result.stdout + result.stderr).splitlines() if str(copy) in line]
    assert result.returncode == 0 and not ours, result.stdout + result.stderr
