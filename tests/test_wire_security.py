"""The secured link (``assets/zenoh/`` filled in by ``mirrax zenoh-certs``) on loopback, with
certificates each test makes itself: mutual TLS, user/password and the robot's ACL let the station
command the robot and refuse everyone else.

"Does not arrive" is checked after a positive control: the forbidden sender publishes first, then
a message that must arrive is sent (on the sender's own link where it has one, and by the
station), and only once that has arrived is the forbidden message looked for.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
import threading
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import zenoh
from cryptography import x509
from cryptography.x509.oid import NameOID
from waiting import until

from mirrax.cli import main as mirrax_main
from mirrax.commands import zenoh_certs
from mirrax.commands.zenoh_certs import CLIENTS, IDENTITIES, ZenohSecuritySet, make_zenoh_set
from robot_agent.wire import messages as m
from robot_agent.wire.keys import DEFAULT_NAMESPACE, TOPICS, Direction
from robot_agent.wire.keys import topic as lookup_topic
from robot_agent.wire.session import (
    DEFAULT_PORT,
    Bus,
    SessionError,
    ZenohOptions,
    build_config,
    free_tcp_port,
    open_session,
)

pytestmark = pytest.mark.timeout(180)
ROOT = Path(__file__).resolve().parents[1]
NS = "mirrax"
URDF = "<robot name='mirrax'/>"
OPERATOR_TOPICS = tuple(t.name for t in TOPICS.values() if t.direction is Direction.OPERATOR_TO_ROBOT)
ARRIVAL_S = 20.0  # generous: the machines are shared and busy


@pytest.fixture
def zset(tmp_path: Path) -> ZenohSecuritySet:
    return make_zenoh_set(tmp_path / "zenoh", port=free_tcp_port())


def variant(zset: ZenohSecuritySet, profile: Path, name: str, edit: Callable[[str], str]) -> Path:
    """A copy of ``profile`` changed by ``edit``, for a client that is not what the profile says."""
    text = profile.read_text()
    changed = edit(text)
    assert changed != text, f"{name}: the edit changed nothing"
    path = zset.folder / f"{name}.json5"
    path.write_text(changed)
    return path


def without_client_certificate(text: str) -> str:
    return re.sub(r".*(connect_certificate|connect_private_key|enable_mtls).*\n", "", text)


def without_own_acl(text: str) -> str:
    """The recorder's profile stops its own publications; a thief of its key would drop that, so
    the robot's ACL alone is what refuses them."""
    return text[: text.index("  access_control:")] + "}\n"


def with_login(text: str, user: str, password: str) -> str:
    return re.sub(r'user: "[^"]*", password: "[^"]*"', f'user: "{user}", password: "{password}"', text)


class RobotSide:
    """The robot's end of the link: subscribed to every operator topic (undecoded, so any payload
    counts), answering robot_description, publishing odom on demand."""

    def __init__(self, profile: Path) -> None:
        self.bus = Bus.open(ZenohOptions.agent(config_file=profile), NS)
        self.lock = threading.Lock()
        self.arrived: list[tuple[str, bytes]] = []
        for name in OPERATOR_TOPICS:
            self.bus.subscribe_raw(name, lambda raw, _enc, name=name: self._add(name, raw))
        self.bus.declare_latched("robot_description", m.string_msg(URDF))

    def _add(self, name: str, raw: bytes) -> None:
        with self.lock:
            self.arrived.append((name, raw))

    def got(self, name: str, raw: bytes) -> bool:
        with self.lock:
            return (name, raw) in self.arrived

    def topics(self) -> set[str]:
        with self.lock:
            return {name for name, _ in self.arrived}

    def peers(self) -> int:
        """Sessions linked to the robot (tools are its clients, so not in peers_zid)."""
        return len(list(self.bus.session.info.transports()))

    def publish_odom(self) -> None:
        self.bus.publish("odom", m.odometry(1.0, 0.5, 0.25, 0.0))

    def heard_by(self, bus: Bus) -> bool:
        """Whether ``bus`` hears the robot's odom (published until it does, or the deadline)."""
        odom: list[object] = []
        bus.subscribe("odom", lambda msg, _raw: odom.append(msg))

        def published_and_heard() -> bool:
            self.publish_odom()
            return bool(odom)

        return until(published_and_heard, ARRIVAL_S, step=0.05)


@pytest.fixture
def robot(zset: ZenohSecuritySet) -> Iterator[RobotSide]:
    side = RobotSide(zset.robot_profile)
    yield side
    side.bus.close()


@pytest.fixture
def open_bus() -> Iterator[Callable[..., Bus]]:
    """Open a tool's bus on a profile; every bus opened is closed at the end of the test."""
    opened: list[Bus] = []

    def opener(profile: Path | None, wait_s: float = 0.0, **explicit: object) -> Bus:
        bus = Bus.open(ZenohOptions.tool(config_file=profile, **explicit), NS, wait_s=wait_s)
        opened.append(bus)
        return bus

    yield opener
    for bus in opened:
        bus.close()


def put_raw(bus: Bus, name: str, payload: bytes) -> None:
    bus._put(lookup_topic(name), payload)


def station_control(robot: RobotSide, station: Bus, marker: bytes) -> None:
    """The positive control: a station's estop reaches the robot (so anything sent before it on a
    working link has been delivered or refused by now)."""
    assert station.wait_matched("estop", ARRIVAL_S)
    put_raw(station, "estop", marker)
    assert until(lambda: robot.got("estop", marker), ARRIVAL_S), "the station's control message did not arrive"


# -- the profiles and the command that makes them ----------------------------------------------


def test_zenoh_certs_writes_a_ca_three_identities_and_filled_profiles(tmp_path: Path, capsys) -> None:
    out = tmp_path / "set"
    assert mirrax_main(["zenoh-certs", "--out", str(out), "--port", "17999", "--ns", "cell_b"]) == 0
    assert "tls/127.0.0.1:17999" in capsys.readouterr().out
    ca = x509.load_pem_x509_certificate((out / "ca.pem").read_bytes())
    for who in IDENTITIES:
        cert = x509.load_pem_x509_certificate((out / f"{who}.pem").read_bytes())
        assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == who
        cert.verify_directly_issued_by(ca)
        for secret in (f"{who}.key", f"{who}.json5"):
            assert (out / secret).stat().st_mode & 0o077 == 0, f"{secret} is readable by others"
        profile = (out / f"{who}.json5").read_text()
        assert "{{" not in profile and f"{out.absolute()}/ca.pem" in profile
    names = x509.load_pem_x509_certificate((out / "robot.pem").read_bytes()).extensions.get_extension_for_class(
        x509.SubjectAlternativeName).value
    assert "127.0.0.1" in {str(ip) for ip in names.get_values_for_type(x509.IPAddress)}
    users = dict(line.split(":", 1) for line in (out / "users.txt").read_text().split())
    assert set(users) == set(CLIENTS)
    for who in CLIENTS:
        assert f'user: "{who}", password: "{users[who]}"' in (out / f"{who}.json5").read_text()
    assert '"cell_b/cmd_$*", "cell_b/estop"' in (out / "robot.json5").read_text()


def test_zenoh_certs_defaults_are_the_wires() -> None:
    # zenoh_certs spells them out so that building mirrax's parser does not import zenoh
    assert (zenoh_certs.DEFAULT_NAMESPACE, zenoh_certs.DEFAULT_PORT) == (DEFAULT_NAMESPACE, DEFAULT_PORT)


@pytest.mark.parametrize(("argv", "complaint"), [
    (["--robot-host", "not a host"], "--robot-host 'not a host'"),
    (["--port", "70000"], "port 70000"),
    (["--ns", "bad ns"], "namespace"),
    (["--days", "0"], "--days"),
])
def test_zenoh_certs_names_a_bad_input_in_one_line(tmp_path: Path, capsys, argv: list[str], complaint: str) -> None:
    assert mirrax_main(["zenoh-certs", "--out", str(tmp_path / "set"), *argv]) == 2
    err = capsys.readouterr().err
    assert complaint in err and err.count("\n") == 1, err


def test_zenoh_certs_does_not_overwrite_a_set_without_force(tmp_path: Path, capsys) -> None:
    out = tmp_path / "set"
    assert mirrax_main(["zenoh-certs", "--out", str(out)]) == 0
    ca = (out / "ca.pem").read_bytes()
    assert mirrax_main(["zenoh-certs", "--out", str(out)]) == 2
    assert "exists: pass --force" in capsys.readouterr().err
    assert (out / "ca.pem").read_bytes() == ca
    assert mirrax_main(["zenoh-certs", "--out", str(out), "--force"]) == 0
    assert (out / "ca.pem").read_bytes() != ca


def test_the_profiles_keep_their_tls_endpoints_and_our_loopback_defaults(zset: ZenohSecuritySet) -> None:
    def get(config: zenoh.Config, key: str) -> object:
        return json.loads(config.get_json(key))

    robot = build_config(ZenohOptions.agent(config_file=zset.robot_profile))
    assert get(robot, "listen/endpoints") == [zset.endpoint]
    assert get(robot, "connect/endpoints") == []
    for who in CLIENTS:
        tool = build_config(ZenohOptions.tool(config_file=zset.folder / f"{who}.json5"))
        assert get(tool, "connect/endpoints") == [zset.endpoint]
        assert get(tool, "listen/endpoints") == []
    assert (get(robot, "mode"), get(tool, "mode")) == ("peer", "client")
    for config in (robot, tool):
        assert get(config, "scouting/multicast/enabled") is False
        assert get(config, "scouting/gossip/enabled") is False
        assert get(config, "transport/shared_memory/enabled") is False


def test_the_robot_profile_refuses_a_plain_tcp_listener(zset: ZenohSecuritySet) -> None:
    # `mirrax agent --zenoh-config robot.json5 --listen tcp/...` must not open an unsecured door.
    options = ZenohOptions.agent(config_file=zset.robot_profile, listen=[f"tcp/127.0.0.1:{free_tcp_port()}"])
    with pytest.raises(SessionError, match="Unsupported protocol: tcp"):
        open_session(options).close()


def test_the_acl_covers_every_operator_topic() -> None:
    # The robot's ACL names the commands as cmd_$* and estop; a new operator topic outside both
    # would be refused even from the station.
    allowed = [zenoh.KeyExpr(f"{NS}/cmd_$*"), zenoh.KeyExpr(f"{NS}/estop")]
    for name in OPERATOR_TOPICS:
        assert any(ke.includes(zenoh.KeyExpr(f"{NS}/{name}")) for ke in allowed), name


# -- the link --------------------------------------------------------------------------------


def test_the_station_commands_the_robot_over_tls(zset: ZenohSecuritySet, robot: RobotSide, open_bus) -> None:
    station = open_bus(zset.station_profile)
    assert until(lambda: robot.peers() == 1, ARRIVAL_S)
    for name in OPERATOR_TOPICS:  # every command, cmd_vel and estop among them
        assert station.wait_matched(name, ARRIVAL_S), name
        put_raw(station, name, f"station {name}".encode())
    assert until(lambda: robot.topics() == set(OPERATOR_TOPICS), ARRIVAL_S), robot.topics()
    for name in OPERATOR_TOPICS:
        assert robot.got(name, f"station {name}".encode())
    # and it reads the robot: the latched description and telemetry
    assert station.get_latched("robot_description", ARRIVAL_S).data == URDF
    assert robot.heard_by(station)


STRANGERS = (
    "bare tcp",  # a bare Zenoh peer, as in the issue: no profile, plain tcp to the robot's port
    "no certificate",  # TLS that trusts the robot but shows no certificate (right password)
    "another CA",  # a certificate called "station" from another CA (right password)
    "wrong password",  # the station's certificate with a guessed password
)


def stranger(zset: ZenohSecuritySet, kind: str) -> tuple[Path | None, dict[str, object]]:
    """The profile and explicit options of a stranger of ``kind``."""
    if kind == "bare tcp":
        return None, {"connect": [zset.endpoint.replace("tls/", "tcp/")]}
    if kind == "no certificate":
        edit = without_client_certificate
    elif kind == "another CA":
        other = make_zenoh_set(zset.folder / "other", port=free_tcp_port())
        edit = lambda t: t.replace(str(zset.folder / "station"), str(other.folder / "station"))  # noqa: E731
    else:
        edit = lambda t: with_login(t, "station", "guessed")  # noqa: E731
    return variant(zset, zset.station_profile, kind.replace(" ", "_"), edit), {}


@pytest.mark.parametrize("kind", list(STRANGERS))
def test_a_stranger_cannot_connect_and_nothing_it_sends_arrives(
    zset: ZenohSecuritySet, robot: RobotSide, open_bus, kind: str
) -> None:
    profile, explicit = stranger(zset, kind)
    with pytest.raises(SessionError, match="Unable to connect"):  # as a client it fails at once
        open_session(ZenohOptions.tool(config_file=profile, **explicit)).close()
    intruder = open_bus(profile, mode="peer", **explicit)  # as a peer it opens and keeps trying
    station = open_bus(zset.station_profile)
    station_control(robot, station, b"control 1")
    for name in ("estop", "cmd_vel"):
        put_raw(intruder, name, b"stranger")
    station_control(robot, station, b"control 2")
    assert not robot.got("estop", b"stranger") and not robot.got("cmd_vel", b"stranger")
    assert robot.peers() == 1  # the station alone
    assert list(intruder.session.info.peers_zid()) == []


def test_the_recorder_reads_but_cannot_command(zset: ZenohSecuritySet, robot: RobotSide, open_bus) -> None:
    recorder = open_bus(variant(zset, zset.recorder_profile, "recorder_without_own_acl", without_own_acl))
    station = open_bus(zset.station_profile)
    assert until(lambda: robot.peers() == 2, ARRIVAL_S)
    # it reads: telemetry and the latched description
    assert robot.heard_by(recorder)
    assert recorder.get_latched("robot_description", ARRIVAL_S).data == URDF
    # it cannot command: the robot's subscriptions are known to it, so its puts are really sent ...
    station_control(robot, station, b"latch")
    for name in ("estop", "cmd_vel"):
        assert recorder.wait_matched(name, ARRIVAL_S), name
        put_raw(recorder, name, b"release" if name == "estop" else b"drive")
    # ... and refused by the robot: on the recorder's own link a later query is answered, and the
    # station's next message arrives, after the refused ones would have
    assert recorder.get_latched("robot_description", ARRIVAL_S) is not None
    station_control(robot, station, b"control")
    assert not robot.got("estop", b"release") and not robot.got("cmd_vel", b"drive")


def test_a_station_certificate_with_the_recorders_login_gets_nothing(
    zset: ZenohSecuritySet, robot: RobotSide, open_bus
) -> None:
    # Both halves of an identity must name the same role: this one is let onto the link (its
    # certificate and its login are each valid) but no ACL subject matches it.
    mixed = open_bus(variant(zset, zset.station_profile, "station_cert_recorder_login",
                             lambda t: with_login(t, "recorder", zset.passwords["recorder"])))
    station = open_bus(zset.station_profile)
    assert until(lambda: robot.peers() == 2, ARRIVAL_S)
    odom: list[object] = []
    mixed.subscribe("odom", lambda msg, _raw: odom.append(msg))
    for name in ("estop", "cmd_vel"):
        put_raw(mixed, name, b"mixed")
    assert robot.heard_by(station)  # the robot published odom until the station heard it
    station_control(robot, station, b"control")
    assert odom == []
    assert not robot.got("estop", b"mixed") and not robot.got("cmd_vel", b"mixed")


def test_the_recorder_profile_as_it_is_reads_and_publishes_nothing(zset: ZenohSecuritySet, open_bus) -> None:
    # Against a robot that forgot its ACL, the recorder's own ACL still keeps it from commanding.
    careless = RobotSide(variant(zset, zset.robot_profile, "robot_without_acl",
                                 lambda t: t.replace("access_control: {\n    enabled: true", "access_control: {\n"
                                                     "    enabled: false")))
    try:
        recorder = open_bus(zset.recorder_profile)
        station = open_bus(zset.station_profile)
        assert careless.heard_by(recorder)
        assert recorder.wait_matched("estop", ARRIVAL_S)
        put_raw(recorder, "estop", b"release")
        assert recorder.get_latched("robot_description", ARRIVAL_S) is not None  # its link is flushed
        station_control(careless, station, b"control")
        assert not careless.got("estop", b"release")
    finally:
        careless.bus.close()


# -- the real agent ----------------------------------------------------------------------------


class Statuses:
    """Every RobotStatus the station hears."""

    def __init__(self, bus: Bus) -> None:
        self.lock = threading.Lock()
        self.heard: list[object] = []
        bus.subscribe("status", lambda msg, _raw: self._add(msg))

    def _add(self, msg: object) -> None:
        with self.lock:
            self.heard.append(msg)

    def since(self, index: int) -> list[object]:
        with self.lock:
            return self.heard[index:]

    def count(self) -> int:
        with self.lock:
            return len(self.heard)

    def wait(self, pred: Callable[[object], bool], timeout: float = ARRIVAL_S) -> int:
        """Index of the first status from now on for which ``pred`` holds."""
        start = self.count()
        found: list[int] = []

        def check() -> bool:
            for i, msg in enumerate(self.since(start)):
                if pred(msg):
                    found.append(start + i)
                    return True
            return False

        assert until(check, timeout, step=0.01), f"no status matched; last: {self.since(-1)}"
        return found[0]


def test_the_agent_stays_latched_when_a_stranger_releases(zset: ZenohSecuritySet, open_bus, tmp_path: Path) -> None:
    stderr = (tmp_path / "agent.stderr").open("w")
    agent = subprocess.Popen(
        [sys.executable, "-m", "mirrax.cli", "agent", "--sim", "--zenoh-config", str(zset.robot_profile),
         "--duration", "170"],  # stops by itself should this test die without closing it
        cwd=ROOT, stdout=subprocess.DEVNULL, stderr=stderr)
    try:
        station = open_bus(zset.station_profile, wait_s=120.0)  # the agent starts meanwhile
        statuses = Statuses(station)
        statuses.wait(lambda s: True, timeout=120.0)  # the simulated world takes a while to load
        assert station.wait_matched("estop", ARRIVAL_S)
        station.publish("estop", m.bool_msg(True))
        statuses.wait(lambda s: s.estop)
        latched_from = statuses.count()

        recorder = open_bus(variant(zset, zset.recorder_profile, "recorder_without_own_acl", without_own_acl))
        bare = open_bus(None, mode="peer", connect=[zset.endpoint.replace("tls/", "tcp/")])  # keeps trying
        assert recorder.wait_matched("estop", ARRIVAL_S)
        recorder.publish("estop", m.bool_msg(False))
        bare.publish("estop", m.bool_msg(False))
        assert recorder.get_latched("robot_description", ARRIVAL_S) is not None  # its link is flushed
        station.publish("cmd_vel", m.twist(0.0))  # the control: the agent reports it
        statuses.wait(lambda s: s.last_command == "cmd_vel")
        assert all(s.estop for s in statuses.since(latched_from)), "a stranger released the e-stop"

        station.publish("estop", m.bool_msg(False))  # the station alone may release it
        statuses.wait(lambda s: not s.estop)
        # its start-up line names where it really listens: the profile's endpoint, not our default
        assert f"simulated robot on {zset.endpoint}," in (tmp_path / "agent.stderr").read_text()
    finally:
        agent.terminate()
        try:
            agent.wait(20)
        except subprocess.TimeoutExpired:
            agent.kill()
            agent.wait(10)
        stderr.close()
