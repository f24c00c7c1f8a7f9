"""Who may command the robot: Zenoh user-password authentication and access control, for real.

A "daemon" session (peer, tcp/127.0.0.1:<free port>, no scouting) holds a queryable on every
``bodylink/cmd/<name>`` and a subscriber on ``bodylink/headset/pose``; other sessions connect to it
with good, wrong or no credentials. A refused put is judged against a barrier: a put of a trusted
peer sent afterwards that does arrive. The config checks and the secret-file checks are pure.
"""

from __future__ import annotations

import ipaddress
import json
import shutil
import subprocess
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st
from kit.realtime import REAL_CLOCK_BODY_AGE_LIMITS, wait_until
from kit.zenoh_loopback import loopback_endpoint
from pydantic import ValidationError

from daemon.config.models import ZenohConfig
from daemon.report.zenoh_security import (
    ZenohAccessControlConfig,
    ZenohSecurityConfig,
    ZenohSecurityError,
    ZenohTlsConfig,
    access_control_json,
    apply_security,
    check_exposure,
    is_loopback_endpoint,
    security_entries,
)
from daemon.report.zenoh_session import zenoh_config
from protocol.keys import COMMANDS, Keys

pytestmark = pytest.mark.slow  # Zenoh sessions and routers

zenoh = pytest.importorskip("zenoh")

KEYS = Keys()
GET_TIMEOUT_S = 0.5  # a get toward no reachable queryable returns at once; this bounds the rest [s]
PASSWORDS = {
    "bodylink": "daemon-secret",
    "operator": "op-secret",
    "headset": "hs-secret",
    "viewer": "vw-secret",
}


def write_private(path: Path, text: str, mode: int = 0o600) -> str:
    path.write_text(text, encoding="utf-8")
    path.chmod(mode)
    return str(path)


def write_dictionary(directory: Path) -> str:
    lines = "".join(f"{user}:{password}\n" for user, password in PASSWORDS.items())
    return write_private(directory / "zenoh-users.txt", lines)


def daemon_security(directory: Path, access: ZenohAccessControlConfig | None = None) -> ZenohSecurityConfig:
    return ZenohSecurityConfig(
        user="bodylink",
        password_file=write_private(directory / "daemon.password", PASSWORDS["bodylink"] + "\n"),
        dictionary_file=write_dictionary(directory),
        access_control=access or ZenohAccessControlConfig(),
    )


def client_security(directory: Path, user: str, password: str) -> ZenohSecurityConfig:
    return ZenohSecurityConfig(
        user=user, password_file=write_private(directory / f"{user}.password", password)
    )


@dataclass
class FakeDaemon:
    """The daemon's side of the wire: command queryables, a pose subscriber, a state publisher."""

    session: Any
    endpoint: str
    poses: list[str] = field(default_factory=list)
    alive: list[str] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)
    declared: list[Any] = field(default_factory=list)

    def start(self) -> None:
        for name in COMMANDS:
            self.declared.append(
                self.session.declare_queryable(
                    KEYS.command(name), lambda query: query.reply(query.key_expr, "ok")
                )
            )
        self.declared.append(self.session.declare_subscriber(KEYS.headset_pose, self._on_pose))
        # As the HoloLens source does: with history, so a token declared earlier is reported too.
        self.declared.append(
            self.session.liveliness().declare_subscriber(
                f"{KEYS.prefix}/headset/**", self._on_alive, history=True
            )
        )
        self.state = self.session.declare_publisher(KEYS.state)

    def _on_pose(self, sample: Any) -> None:  # a Zenoh thread
        with self.lock:
            self.poses.append(sample.payload.to_string())

    def _on_alive(self, sample: Any) -> None:  # a Zenoh thread
        with self.lock:
            self.alive.append(str(sample.key_expr))

    def sees_alive(self, key: str) -> bool:
        with self.lock:
            return key in self.alive

    def received(self, payload: str) -> bool:
        with self.lock:
            return payload in self.poses

    def peers(self) -> set[str]:
        """The ids of the sessions connected to the daemon, peers and clients alike."""
        return {str(transport.zid) for transport in self.session.info.transports()}


def open_daemon(security: ZenohSecurityConfig, endpoint: str | None = None) -> FakeDaemon:
    """The daemon's session: peer mode, no scouting (the daemon's own builder), listening on loopback."""
    endpoint = endpoint or loopback_endpoint()
    zc = zenoh_config(ZenohConfig(listen=(endpoint,), security=security))  # the daemon role: it listens
    daemon = FakeDaemon(zenoh.open(zc), endpoint)
    daemon.start()
    return daemon


def peer_config(endpoint: str, security: ZenohSecurityConfig | None, mode: str = "peer") -> Any:
    """A session that only connects to ``endpoint``: a headset (peer) or the bodylink CLI (client)."""
    # Nothing to listen on: the session builder gives it the client role (its own credentials and
    # TLS connect side only), as `bodylink arm` and the bridges use the daemon's own section.
    return zenoh_config(
        ZenohConfig(mode=mode, listen=(), connect=(endpoint,), security=security or ZenohSecurityConfig())
    )


def open_peer(endpoint: str, security: ZenohSecurityConfig | None, mode: str = "peer") -> Any:
    return zenoh.open(peer_config(endpoint, security, mode))


def replies(peer: Any, command: str) -> list[str]:
    return [
        reply.ok.payload.to_string()
        for reply in peer.get(KEYS.command(command), timeout=GET_TIMEOUT_S)
        if reply.ok
    ]


def put_is_refused(daemon: FakeDaemon, peer: Any, trusted: Any, tag: str) -> bool:
    """Put from ``peer``, then from ``trusted``: True when only the trusted one's arrived."""
    peer.put(KEYS.headset_pose, f"{tag}: refused?")
    trusted.put(KEYS.headset_pose, f"{tag}: barrier")
    wait_until(lambda: daemon.received(f"{tag}: barrier"), "the trusted peer's put")
    time.sleep(0.05)  # the other link's put, were it let through, would be in by now
    return not daemon.received(f"{tag}: refused?")


@pytest.fixture(scope="module")
def auth_daemon(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[FakeDaemon, Any]]:
    """A daemon with authentication only, and a trusted peer (the operator) connected to it."""
    directory = tmp_path_factory.mktemp("auth")
    daemon = open_daemon(daemon_security(directory))
    trusted = open_peer(daemon.endpoint, client_security(directory, "operator", PASSWORDS["operator"]))
    try:
        wait_until(lambda: len(daemon.peers()) == 1, "the trusted peer")
        yield daemon, trusted
    finally:
        trusted.close()
        daemon.session.close()


@pytest.mark.realtime  # Zenoh sessions, waits in wall time
def test_valid_credentials_command_and_publish(auth_daemon: tuple[FakeDaemon, Any], tmp_path: Path) -> None:
    daemon, _ = auth_daemon
    headset = open_peer(daemon.endpoint, client_security(tmp_path, "headset", PASSWORDS["headset"]))
    try:
        assert [str(zid) for zid in headset.info.peers_zid()] == [str(daemon.session.info.zid())]
        assert replies(headset, "arm") == ["ok"]
        headset.put(KEYS.headset_pose, "pose 1")
        wait_until(lambda: daemon.received("pose 1"), "the authenticated put")
    finally:
        headset.close()


@pytest.mark.realtime  # Zenoh sessions, waits in wall time
@pytest.mark.parametrize(
    ("user", "password"),
    [(None, None), ("headset", "wrong-secret"), ("intruder", "hs-secret")],
    ids=["no-credentials", "wrong-password", "unknown-user"],
)
def test_unauthenticated_peer_is_refused(
    auth_daemon: tuple[FakeDaemon, Any], tmp_path: Path, user: str | None, password: str | None
) -> None:
    daemon, trusted = auth_daemon
    security = None if user is None or password is None else client_security(tmp_path, user, password)
    intruder = open_peer(daemon.endpoint, security)
    try:
        assert list(intruder.info.peers_zid()) == []  # Zenoh closed the link during the handshake
        assert str(intruder.info.zid()) not in daemon.peers()
        assert replies(intruder, "arm") == []
        assert put_is_refused(daemon, intruder, trusted, f"{user}")
    finally:
        intruder.close()


@pytest.mark.realtime  # Zenoh sessions, waits in wall time
def test_a_refused_client_session_fails_to_open(auth_daemon: tuple[FakeDaemon, Any], tmp_path: Path) -> None:
    # Client mode (the bodylink CLI) needs its one link: a refused one is an error at once.
    daemon, _ = auth_daemon
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        zenoh.open(peer_config(daemon.endpoint, client_security(tmp_path, "operator", "wrong"), "client"))
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        zenoh.open(peer_config(daemon.endpoint, None, "client"))


@pytest.mark.realtime  # Zenoh sessions, waits in wall time
@pytest.mark.parametrize("mode", ["peer", "client"])
def test_access_control_decides_who_may_command(tmp_path: Path, mode: str) -> None:
    # A client routes every query and put through the daemon: only the ingress rules stop it. A
    # peer sends only toward declarations it has seen: the egress rules must let those through.
    access = ZenohAccessControlConfig(
        enabled=True,
        may_command=("bodylink", "operator"),
        may_stop=("headset",),
        may_publish_pose=("headset",),
    )
    security = daemon_security(tmp_path, access)
    daemon = open_daemon(security)
    # The bodylink CLI on the daemon's machine: the same section, as a client (the daemon's own user).
    cli = open_peer(daemon.endpoint, security, mode)
    headset = open_peer(daemon.endpoint, client_security(tmp_path, "headset", PASSWORDS["headset"]), mode)
    viewer = open_peer(daemon.endpoint, client_security(tmp_path, "viewer", PASSWORDS["viewer"]), mode)
    states: list[str] = []
    watch = viewer.declare_subscriber(KEYS.state, lambda sample: states.append(sample.payload.to_string()))
    try:
        wait_until(lambda: len(daemon.peers()) == 3, "three authenticated peers")
        assert replies(cli, "arm") == ["ok"]
        assert replies(headset, "stop") == ["ok"] and replies(headset, "disarm") == ["ok"]
        assert replies(headset, "arm") == [] and replies(headset, "mode") == []
        assert all(replies(viewer, name) == [] for name in COMMANDS)
        assert put_is_refused(daemon, viewer, headset, "viewer")  # the barrier: the headset may publish
        assert put_is_refused(daemon, cli, headset, "cli")  # commanding is not publishing
        intruding_token = viewer.liveliness().declare_token(f"{KEYS.headset_alive}/viewer")
        headset_token = headset.liveliness().declare_token(KEYS.headset_alive)
        wait_until(lambda: daemon.sees_alive(KEYS.headset_alive), "the headset's token")
        time.sleep(0.05)  # the viewer's, declared first, would be in by now
        assert not daemon.sees_alive(f"{KEYS.headset_alive}/viewer")
        intruding_token.undeclare()
        headset_token.undeclare()

        # Authenticated but not allowed to command: still connected, and may observe (may_observe null).
        def state_arrived() -> bool:
            daemon.state.put("tick")
            return bool(states)

        wait_until(state_arrived, "the state at the viewer")
    finally:
        watch.undeclare()
        for peer in (cli, headset, viewer):
            peer.close()
        daemon.session.close()


@pytest.mark.realtime  # Zenoh sessions, waits in wall time
@pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl command to make certificates")
def test_mutual_tls_with_authentication(tmp_path: Path) -> None:
    def run(*args: str) -> None:
        subprocess.run(["openssl", *args], cwd=tmp_path, check=True, capture_output=True)

    ec = ("-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes")
    run("req", "-x509", *ec, "-keyout", "ca.key", "-out", "ca.pem", "-days", "2", "-subj", "/CN=test-ca")
    (tmp_path / "san.cnf").write_text("subjectAltName=IP:127.0.0.1\n")
    for name in ("daemon", "headset"):
        run("req", *ec, "-keyout", f"{name}.key", "-out", f"{name}.csr", "-subj", f"/CN={name}")
        run("x509", "-req", "-in", f"{name}.csr", "-CA", "ca.pem", "-CAkey", "ca.key", "-CAcreateserial",
            "-out", f"{name}.pem", "-days", "2", "-extfile", "san.cnf")  # fmt: skip
        (tmp_path / f"{name}.key").chmod(0o600)

    def tls(name: str | None) -> ZenohTlsConfig:
        paths = (
            {}
            if name is None
            else {"certificate": f"{tmp_path}/{name}.pem", "private_key": f"{tmp_path}/{name}.key"}
        )
        return ZenohTlsConfig(root_ca_certificate=str(tmp_path / "ca.pem"), mutual=name is not None, **paths)

    security = daemon_security(tmp_path).model_copy(update={"tls": tls("daemon")})
    daemon = open_daemon(security, loopback_endpoint().replace("tcp/", "tls/"))
    headset_security = client_security(tmp_path, "headset", PASSWORDS["headset"])
    headset = open_peer(daemon.endpoint, headset_security.model_copy(update={"tls": tls("headset")}))
    no_certificate = open_peer(daemon.endpoint, headset_security.model_copy(update={"tls": tls(None)}))
    try:
        assert replies(headset, "arm") == ["ok"]
        assert list(no_certificate.info.peers_zid()) == [] and replies(no_certificate, "arm") == []
    finally:
        headset.close()
        no_certificate.close()
        daemon.session.close()


# --- the config and its checks (no network) ---------------------------------------------------------


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"user": "bodylink"}, "go together"),
        ({"password_file": "p"}, "go together"),
        ({"dictionary_file": "d"}, "needs the daemon's own user"),
        ({"user": "a", "password_file": "p", "access_control": {"enabled": True}}, "dictionary_file"),
        ({"user": "a:b", "password_file": "p"}, "should match pattern"),
        ({"access_control": {"may_command": ["has space"]}}, "not a username"),
        ({"access_control": {"may_observe": []}}, "use null"),
        ({"tls": {"root_ca_certificate": "ca.pem", "certificate": "c.pem"}}, "go together"),
        ({"tls": {"root_ca_certificate": "ca.pem", "mutual": True}}, "needs this side's certificate"),
        ({"password": "inline"}, "Extra inputs are not permitted"),
    ],
)
def test_inconsistent_sections_are_refused(fields: dict[str, Any], message: str) -> None:
    with pytest.raises(ValidationError, match=message):
        ZenohSecurityConfig.model_validate(fields)


FULL = ZenohSecurityConfig(
    user="bodylink",
    password_file="p",
    dictionary_file="d",
    access_control=ZenohAccessControlConfig(enabled=True, may_command=("operator",)),
)


@pytest.mark.parametrize(
    ("listen", "connect", "security", "expected"),
    [
        (["tcp/127.0.0.1:7447", "tcp/[::1]:7447", "tcp/localhost:7447"], [], ZenohSecurityConfig(), []),
        (["unixsock-stream/bodylink.sock"], [], ZenohSecurityConfig(), []),
        (["tcp/192.168.1.30:7447"], [], ZenohSecurityConfig(), ["dictionary_file", "access_control"]),
        (["tcp/0.0.0.0:7447"], [], ZenohSecurityConfig(), ["dictionary_file", "access_control"]),
        (
            ["tcp/lab-pc.local:7447"],
            [],
            FULL.model_copy(update={"access_control": ZenohAccessControlConfig()}),
            ["access_control"],
        ),
        (["tcp/192.168.1.30:7447"], [], ZenohSecurityConfig(allow_unauthenticated_network=True), []),
        (["tcp/192.168.1.30:7447"], [], FULL, []),
        (["tcp/127.0.0.1:7447"], [], ZenohSecurityConfig(user="headset", password_file="p"), ["every peer"]),
        ([], ["tcp/192.168.1.30:7447"], ZenohSecurityConfig(user="headset", password_file="p"), []),
        (["tcp/192.168.1.30:7447"], ["tcp/192.168.1.1:7447"], FULL, ["carries no peer username"]),
        (["tls/192.168.1.30:7447"], [], FULL, ["certificate and private_key"]),
        ([], ["tls/192.168.1.30:7447"], ZenohSecurityConfig(), ["root_ca_certificate"]),
    ],
)
def test_check_exposure(
    listen: list[str], connect: list[str], security: ZenohSecurityConfig, expected: list[str]
) -> None:
    problems = check_exposure(listen, security, connect)
    assert len(problems) == len(expected), problems
    for problem, fragment in zip(problems, expected, strict=True):
        assert fragment in problem


@given(st.ip_addresses(v=4))
def test_only_loopback_addresses_are_loopback(address: ipaddress.IPv4Address) -> None:
    assert is_loopback_endpoint(f"tcp/{address}:7447") == (address in ipaddress.ip_network("127.0.0.0/8"))


def test_unsafe_or_malformed_secret_files_are_refused(tmp_path: Path) -> None:
    security = daemon_security(tmp_path)
    Path(str(security.password_file)).chmod(0o640)
    with pytest.raises(ZenohSecurityError, match=r"zenoh.security.password_file: .* chmod 600"):
        security_entries(security)
    write_private(Path(str(security.password_file)), "  padded\n")
    with pytest.raises(ZenohSecurityError, match="leading or trailing spaces"):
        security_entries(security)
    write_private(Path(str(security.password_file)), "daemon-secret\n")
    write_private(Path(str(security.dictionary_file)), "bodylink:daemon-secret\n# the lab's users\n")
    with pytest.raises(ZenohSecurityError, match="line 2 is not user:password"):
        security_entries(security)
    missing = security.model_copy(update={"dictionary_file": str(tmp_path / "absent.txt")})
    with pytest.raises(ZenohSecurityError, match="dictionary_file: cannot read"):
        security_entries(missing)


def test_names_missing_from_the_dictionary_are_refused(tmp_path: Path) -> None:
    access = ZenohAccessControlConfig(enabled=True, may_command=("operator", "opertor"))
    with pytest.raises(ZenohSecurityError, match=r"access_control.may_command: \['opertor'\]"):
        security_entries(daemon_security(tmp_path, access))
    stranger = daemon_security(tmp_path).model_copy(update={"user": "stranger"})
    with pytest.raises(ZenohSecurityError, match=r"zenoh.security.user: \['stranger'\]"):
        security_entries(stranger)


def test_client_role_sends_only_its_credentials(tmp_path: Path) -> None:
    access = ZenohAccessControlConfig(enabled=True, may_command=("bodylink",))
    entries = security_entries(daemon_security(tmp_path, access), role="client")
    assert entries == {
        "transport/auth/usrpwd/user": "bodylink",
        "transport/auth/usrpwd/password": "daemon-secret",
    }


def test_access_control_json_is_accepted_by_zenoh_under_any_prefix() -> None:
    access = ZenohAccessControlConfig(enabled=True, may_command=("operator",), may_publish_inputs=("bridge",))
    acl = access_control_json(access, prefix="lab2/bodylink")
    assert acl["default_permission"] == "deny"
    assert {subject["id"] for subject in acl["subjects"]} == {
        "lab2/bodylink-command", "lab2/bodylink-inputs", "lab2/bodylink-observe",
    }  # fmt: skip
    assert {"id": "lab2/bodylink-observe"} in acl["subjects"]  # may_observe null: every peer
    assert all(key.startswith("lab2/bodylink/") for rule in acl["rules"] for key in rule["key_exprs"])
    zc = zenoh.Config()
    apply_security(zc, ZenohSecurityConfig(), prefix="lab2/bodylink")  # nothing to insert
    zc.insert_json5("access_control", json.dumps(acl))
    assert '"default_permission":"deny"' in zc.get_json("access_control")


class RefusingConfig:
    """A stand-in ``zenoh.Config`` that refuses the password, as Zenoh refuses a value of the wrong type."""

    def __init__(self) -> None:
        self.inserted: dict[str, str] = {}

    def insert_json5(self, key: str, value: str) -> None:
        if key.endswith("/password"):
            raise ValueError(f"invalid type for {key}: {value}")
        self.inserted[key] = value


def test_a_refused_key_is_named_and_the_password_is_not_shown(tmp_path: Path) -> None:
    security = client_security(tmp_path, "headset", PASSWORDS["headset"])
    config = RefusingConfig()
    with pytest.raises(ZenohSecurityError, match="zenoh refused transport/auth/usrpwd/password") as raised:
        apply_security(config, security, role="client")
    assert config.inserted == {"transport/auth/usrpwd/user": '"headset"'}
    # Zenoh's message quotes the value: the error (and its traceback) must not carry the password.
    assert "<password>" in str(raised.value) and PASSWORDS["headset"] not in str(raised.value)
    assert raised.value.__cause__ is None


# -- the real daemon --------------------------------------------------------------------------------


@pytest.mark.realtime  # Zenoh sessions, waits in wall time, real clock
def test_the_daemon_takes_poses_and_commands_only_from_authenticated_peers(tmp_path: Path) -> None:
    """The whole daemon (head mode: the HoloLens is the body source) with zenoh.security on: a headset
    without credentials neither reaches the body source nor arms the arm; with the headset's
    credentials its poses are used; the operator's CLI with the daemon's own section is answered."""
    import time

    from apps.commands.client import send_command
    from apps.fake_headset import FakeHeadset
    from daemon.clock import MonotonicClock
    from daemon.config.models import Config
    from daemon.runtime import Daemon

    endpoint = loopback_endpoint()
    access = ZenohAccessControlConfig(enabled=True, may_command=("bodylink",), may_publish_pose=("headset",))
    security = daemon_security(tmp_path, access)
    config = Config.model_validate(
        {
            "zenoh": {"listen": [endpoint], "security": security.model_dump()},
            # The pipeline is stepped from this thread between Zenoh calls: a loaded machine
            # starves it past the default 50 ms body limit (not what this test is about).
            "inputs": {"body": {"kind": "hololens"}, "body_age_limits": REAL_CLOCK_BODY_AGE_LIMITS},
            "control": {"mode": "body"},
            "task": {"enabled": False},
            "simulated_operator": {"arm_after_s": None},
        }
    )
    pose = ((0.2, 0.0, 1.5), (0.0, 0.0, 0.0, 1.0))

    def run_for(daemon: Daemon, app: FakeHeadset, seconds: float, until: Any = None) -> Any:
        state = None
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            app.publish_pose(*pose)
            state = daemon.pipeline.step(time.monotonic())
            if until is not None and until(state):
                break
            time.sleep(0.005)
        return state

    with Daemon(config, MonotonicClock()) as daemon:
        body = daemon.pipeline.inputs.body  # type: ignore[attr-defined]
        with FakeHeadset(connect=[endpoint], frame="right_handed_z_up") as intruder:
            state = run_for(daemon, intruder, 1.0)
            assert state is not None and state.sources.body.health == "no_headset"
            assert body.received == 0, "no pose from a peer without credentials"
            nobody = ZenohConfig(listen=(endpoint,))  # the same endpoint, no credentials
            assert send_command(nobody, "arm", None, timeout_s=0.5) is None
        assert daemon.pipeline.status == "disarmed"

        credentials = client_security(tmp_path, "headset", PASSWORDS["headset"])
        with FakeHeadset(connect=[endpoint], frame="right_handed_z_up", security=credentials) as headset:
            state = run_for(daemon, headset, 8.0, until=lambda s: s.sources.body.state == "fresh")
            assert state is not None and state.sources.body.state == "fresh"
            assert body.received >= config.safety.reacquire_frames  # a run of valid poses re-acquires it
            operator = ZenohConfig(listen=(endpoint,), security=security)  # `bodylink arm --config`
            replies: list[Any] = []
            sender = threading.Thread(target=lambda: replies.append(send_command(operator, "arm", None, 5.0)))
            sender.start()  # the loop must keep ticking to answer it
            run_for(daemon, headset, 8.0, until=lambda s: not sender.is_alive())
            sender.join(timeout=8.0)
        assert replies and replies[0] is not None and replies[0].accepted, replies
        assert daemon.pipeline.status == "armed"
