"""Wire protocol over real Zenoh sessions on loopback (free ports, no scouting, no shm)."""

from __future__ import annotations

import json
import os
import threading
import time
import uuid
from pathlib import Path

import pytest

from robot_agent.wire import messages as m
from robot_agent.wire.messages import WireError
from robot_agent.wire.session import (
    DEFAULT_ENDPOINT,
    Bus,
    SessionError,
    ZenohOptions,
    build_config,
    free_tcp_port,
    open_session,
    validate_endpoint,
)
from robot_agent.wire.status import StatusReport

pytestmark = pytest.mark.timeout(20)


def _cfg(config, key):
    return json.loads(config.get_json(key))


def _wait(pred, timeout=3.0):
    deadline = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.005)
    return True


# -------------------------------------------------------------------------------------------
# Sockets of this process, from /proc (to check that nothing leaves loopback)


def _own_socket_inodes() -> set[str]:
    inodes = set()
    for fd in os.listdir("/proc/self/fd"):
        try:
            target = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    return inodes


def _sockets() -> list[tuple[str, str, str]]:
    """(proto, local address hex, state) of this process's inet sockets."""
    own = _own_socket_inodes()
    out = []
    for proto in ("tcp", "tcp6", "udp", "udp6"):
        with open(f"/proc/net/{proto}") as f:
            next(f)
            for line in f:
                cols = line.split()
                if cols[9] in own:
                    out.append((proto, cols[1], cols[3]))
    return out


LOOPBACK_V4 = "0100007F"  # 127.0.0.1 in /proc/net/tcp's little-endian hex
LISTEN = "0A"


# -------------------------------------------------------------------------------------------
# Fixtures


@pytest.fixture
def ns() -> str:
    return f"test_{uuid.uuid4().hex[:8]}/mirrax"


@pytest.fixture
def endpoint() -> str:
    return f"tcp/127.0.0.1:{free_tcp_port()}"


@pytest.fixture
def errors() -> list[tuple[str, Exception]]:
    return []


@pytest.fixture
def pair(ns, endpoint, errors):
    """(robot bus listening on a free loopback port, operator bus connected to it)."""
    before = set(_sockets())
    robot = Bus.open(ZenohOptions.agent(listen=[endpoint]), ns, on_error=lambda t, e: errors.append((t, e)))
    operator = None
    try:
        operator = Bus.open(ZenohOptions(connect=[endpoint]), ns, on_error=lambda t, e: errors.append((t, e)))
        assert _wait(lambda: operator.session.info.peers_zid()), "operator never connected"
        yield robot, operator, before
    finally:
        if operator is not None:
            operator.close()
        robot.close()


# -------------------------------------------------------------------------------------------
# Options and config


def test_defaults_follow_the_spec():
    tool = ZenohOptions()
    assert (tool.mode, tool.listen, tool.connect) == ("client", [], [DEFAULT_ENDPOINT])
    agent = ZenohOptions.agent()
    assert (agent.mode, agent.listen, agent.connect) == ("peer", ["tcp/127.0.0.1:7447"], [])
    assert ZenohOptions.tool(listen=["tcp/127.0.0.1:7448"]).mode == "peer"  # a tool told to listen
    assert ZenohOptions.tool() == tool
    c = build_config(agent)
    assert _cfg(c, "mode") == "peer"
    assert _cfg(c, "listen/endpoints") == ["tcp/127.0.0.1:7447"]
    assert _cfg(c, "connect/endpoints") == []
    assert _cfg(c, "scouting/multicast/enabled") is False
    assert _cfg(c, "scouting/gossip/enabled") is False
    assert _cfg(c, "transport/shared_memory/enabled") is False
    # A tool listens nowhere: never Zenoh's own peer default tcp/[::]:0 (all interfaces).
    assert _cfg(build_config(tool), "listen/endpoints") == []


def test_config_file_wins_where_it_sets_something(tmp_path: Path):
    f = tmp_path / "z.json5"
    f.write_text(
        """{
  // a user's file
  mode: "client",
  connect: { endpoints: ["tcp/127.0.0.1:9000"] },
  scouting: { multicast: { enabled: true } },
  transport: { shared_memory: { enabled: true } },
}"""
    )
    c = build_config(ZenohOptions.tool(config_file=f))
    assert _cfg(c, "mode") == "client"
    assert _cfg(c, "connect/endpoints") == ["tcp/127.0.0.1:9000"]
    assert _cfg(c, "scouting/multicast/enabled") is True  # set by the file
    assert _cfg(c, "scouting/gossip/enabled") is False  # not set: our default
    assert _cfg(c, "transport/shared_memory/enabled") is False  # never on (documented)
    # Options passed explicitly beat the file.
    c = build_config(ZenohOptions(mode="peer", connect=["tcp/127.0.0.1:9001"], config_file=f))
    assert _cfg(c, "mode") == "peer" and _cfg(c, "connect/endpoints") == ["tcp/127.0.0.1:9001"]
    # A file that sets none of our keys gets all of our defaults.
    empty = tmp_path / "empty.json5"
    empty.write_text("{ metadata: { name: 'x', location: 'y' } }")
    c = build_config(ZenohOptions.agent(config_file=empty))
    assert _cfg(c, "listen/endpoints") == ["tcp/127.0.0.1:7447"]
    assert _cfg(c, "scouting/multicast/enabled") is False
    # File listen endpoints are kept over the role default.
    lf = tmp_path / "listen.json5"
    lf.write_text('{ listen: { endpoints: ["tcp/127.0.0.1:9002"] } }')
    assert _cfg(build_config(ZenohOptions.agent(config_file=lf)), "listen/endpoints") == ["tcp/127.0.0.1:9002"]


def test_bad_config_file(tmp_path: Path):
    with pytest.raises(SessionError, match="nope.json5"):
        build_config(ZenohOptions(config_file=tmp_path / "nope.json5"))
    bad = tmp_path / "bad.json5"
    bad.write_text("{ not_a_zenoh_key: 1 }")
    with pytest.raises(SessionError, match="not_a_zenoh_key"):
        build_config(ZenohOptions(config_file=bad))


@pytest.mark.parametrize(
    "ep",
    [
        "tcp/127.0.0.1:7447",
        "udp/127.0.0.1:7447",
        "tls/localhost:7447",
        "quic/[::1]:7447",
        "tcp/127.0.0.1:7447#iface=lo",
        "tcp/127.0.0.1:7447?prio=6-7",
        "unixsock-stream//tmp/mirrax.sock",
    ],
)
def test_good_endpoints(ep):
    assert validate_endpoint(ep, listening=False) == ep


@pytest.mark.parametrize(
    ("ep", "why"),
    [
        ("127.0.0.1:7447", "must start with"),
        ("http/127.0.0.1:7447", "must start with"),
        ("tcp/", "no address"),
        ("tcp/127.0.0.1", "host:port"),
        ("tcp/127.0.0.1:99999", "out of range"),
        ("tcp/127.0.0.1:0", "out of range"),  # port 0 only to listen
        ("tcp/127.0.0.1: 7447", "whitespace"),
        ("", "non-empty"),
    ],
)
def test_bad_endpoints(ep, why):
    with pytest.raises(ValueError, match=why):
        validate_endpoint(ep, listening=False)
    with pytest.raises(ValueError):
        ZenohOptions(connect=[ep])


def test_listen_port_zero_and_client_rules():
    assert ZenohOptions(mode="peer", listen=["tcp/127.0.0.1:0"]).listen == ["tcp/127.0.0.1:0"]
    with pytest.raises(ValueError, match="client does not listen"):
        ZenohOptions(mode="client", listen=["tcp/127.0.0.1:7447"])
    with pytest.raises(SessionError, match="connect endpoint"):
        open_session(ZenohOptions(mode="client", connect=[]))


def test_client_without_agent_fails_fast():
    port = free_tcp_port()
    t0 = time.monotonic()
    with pytest.raises(SessionError, match=f"127.0.0.1:{port}") as info:
        open_session(ZenohOptions(mode="client", connect=[f"tcp/127.0.0.1:{port}"]))
    assert time.monotonic() - t0 < 5.0
    assert "/root/.cargo" not in str(info.value)


def test_a_waiting_client_opens_once_the_robot_listens_and_follows_it_through_a_restart(endpoint):
    said: list[str] = []
    robots: list[Bus] = []

    def on_wait(line: str) -> None:  # the robot comes up only once the client has said it waits
        said.append(line)
        if not robots:
            robots.append(Bus.open(ZenohOptions.agent(listen=[endpoint]), "w"))

    tool = Bus.open(ZenohOptions(connect=[endpoint]), "w", wait_s=60.0, on_wait=on_wait)
    try:
        assert said and f"waiting for the robot at {endpoint}" in said[0], said
        heard: list[float] = []
        tool.subscribe("odom", lambda msg, _raw: heard.append(msg.pose.pose.position.x))
        def heard_from(robot: Bus, x: float) -> bool:
            assert _wait(lambda: robot.wait_matched("odom", 0.1), 30.0)
            return _wait(lambda: robot.publish("odom", m.odometry(0.0, x, 0.0, 0.0)) or x in heard, 30.0)

        assert heard_from(robots[0], 1.0), heard
        robots[0].close()
        robots.append(Bus.open(ZenohOptions.agent(listen=[endpoint]), "w"))  # restarted, same endpoint
        assert heard_from(robots[1], 2.0), heard
    finally:
        tool.close()
        for robot in robots:
            robot.close()


def test_port_in_use(endpoint):
    s = open_session(ZenohOptions.agent(listen=[endpoint]))
    try:
        with pytest.raises(SessionError, match="in use"):
            open_session(ZenohOptions.agent(listen=[endpoint]))
    finally:
        s.close()


# -------------------------------------------------------------------------------------------
# Real traffic


def test_only_loopback_sockets(pair):
    _, _, before = pair
    new = [s for s in _sockets() if s not in before]
    assert any(state == LISTEN for _, _, state in new), "the agent should listen"
    for proto, local, _state in new:
        assert proto in ("tcp", "tcp6"), f"unexpected {proto} socket {local} (scouting should be off)"
        if proto == "tcp":
            assert local.startswith(LOOPBACK_V4 + ":"), f"socket on {local}"
        else:  # only IPv4 loopback endpoints were given
            pytest.fail(f"unexpected tcp6 socket {local}")


def test_hundred_odometry_in_order(pair, errors):
    robot, operator, _ = pair
    got: list[tuple[float, bytes]] = []
    done = threading.Event()

    def on_odom(msg, raw):
        got.append((m.odometry_to_pose2d(msg)[0], raw))
        if len(got) == 100:
            done.set()

    sub = operator.subscribe("odom", on_odom)
    assert robot.wait_matched("odom", 3.0)
    sent = [m.odometry(0.02 * i, float(i), -float(i), 0.01 * i, 0.1) for i in range(100)]
    for msg in sent:
        robot.publish("odom", msg)
    assert done.wait(5.0), f"only {len(got)} of 100 arrived"
    assert [x for x, _ in got] == [float(i) for i in range(100)]
    assert got[57][1] == m.encode(sent[57])
    assert sub.received == 100 and sub.errors == 0 and errors == []


def test_latched_robot_description(pair):
    robot, operator, _ = pair
    urdf = '<?xml version="1.0"?><robot name="MIRRAX"><link name="base_link"/></robot>'
    latched = robot.declare_latched("robot_description", m.string_msg(urdf))
    got = operator.get_latched("robot_description", timeout=3.0)
    assert got is not None and got.data == urdf
    latched.update(m.string_msg(urdf + "<!-- v2 -->"))
    assert operator.get_latched("robot_description", timeout=3.0).data.endswith("v2 -->")
    robot.publish("robot_description", m.string_msg("<robot/>"))  # publish updates it too
    assert operator.get_latched("robot_description", timeout=3.0).data == "<robot/>"
    with pytest.raises(WireError, match="not latched"):
        robot.declare_latched("status", StatusReport(0.0, "idle").to_msg())


def test_latched_value_is_published_when_subscribers_appear(pair, ns, endpoint):
    """As ROS 2's transient-local: a subscriber that was there at the declaration, and the first one
    after a time with none, each get the value as a message, not only by ``get``."""
    robot, operator, _ = pair
    early: list[str] = []
    operator.subscribe("robot_description", lambda msg, _raw: early.append(msg.data))
    assert _wait(lambda: robot.wait_matched("robot_description", 0.1))
    robot.declare_latched("robot_description", m.string_msg("<robot name='a'/>"))
    assert _wait(lambda: early == ["<robot name='a'/>"]), early
    late = Bus.open(ZenohOptions(connect=[endpoint]), ns)
    try:
        got: list[str] = []
        late.subscribe("tf_static", lambda msg, _raw: got.append(msg.transforms[0].child_frame_id))
        robot.declare_latched("tf_static", m.tf_message([m.transform_stamped(0.0, "pan_tilt", "gamma")]))
        assert _wait(lambda: got == ["gamma"]), got
    finally:
        late.close()


def test_get_latched_without_answer_is_none(pair):
    _, operator, _ = pair
    t0 = time.monotonic()
    assert operator.get_latched("robot_description", timeout=0.3) is None
    assert time.monotonic() - t0 < 2.0


def test_malformed_payload_goes_to_on_error_and_subscriber_survives(pair, ns):
    robot, operator, _ = pair
    bad: list[tuple[str, Exception]] = []
    good = []
    arrived = threading.Event()

    def on_cmd_vel(msg, raw):
        good.append(msg)
        arrived.set()

    sub = robot.subscribe("cmd_vel", on_cmd_vel, on_error=lambda t, e: bad.append((t, e)))
    raw_pub = operator.session.declare_publisher(f"{ns}/cmd_vel")
    assert _wait(lambda: raw_pub.matching_status.matching)
    raw_pub.put(b"\x00\x01\x00\x00garbage")
    raw_pub.put(b"")
    assert _wait(lambda: len(bad) == 2)
    for topic, err in bad:
        assert topic == "cmd_vel" and isinstance(err, WireError) and "geometry_msgs/msg/Twist" in str(err)
    operator.publish("cmd_vel", m.twist(0.2, 0.0, 0.1))
    assert arrived.wait(3.0)
    assert m.twist_to_tuple(good[0]) == (0.2, 0.0, 0.1)
    assert (sub.received, sub.errors) == (1, 2)
    raw_pub.undeclare()


def test_declared_type_mismatch_is_refused(pair, ns):
    robot, operator, _ = pair
    bad = []
    robot.subscribe("estop", lambda msg, raw: None, on_error=lambda t, e: bad.append(e))
    pub = operator.session.declare_publisher(f"{ns}/estop", encoding="application/cdr;std_msgs/msg/String")
    assert _wait(lambda: pub.matching_status.matching)
    pub.put(m.encode(m.bool_msg(True)))  # decodes as Bool, but the sender says String
    assert _wait(lambda: bad)
    assert "declared as std_msgs/msg/String" in str(bad[0])
    pub.undeclare()


def test_callback_that_raises_goes_to_on_error(pair, errors):
    robot, operator, _ = pair
    calls = []

    def boom(msg, raw):
        calls.append(msg.data)
        raise RuntimeError("callback bug")

    robot.subscribe("estop", boom)
    assert operator.wait_matched("estop", 3.0)
    operator.publish("estop", m.bool_msg(True))
    operator.publish("estop", m.bool_msg(False))
    assert _wait(lambda: len(calls) == 2)
    assert _wait(lambda: len(errors) == 2)
    assert calls == [True, False]
    assert all(t == "estop" and isinstance(e, RuntimeError) for t, e in errors)


def test_publish_type_checks(pair):
    robot, operator, _ = pair
    with pytest.raises(ValueError, match="carries geometry_msgs/msg/Twist, not std_msgs/msg/Bool"):
        operator.publish("cmd_vel", m.bool_msg(True))
    with pytest.raises(ValueError, match="unknown topic"):
        operator.publish("cmd_velocity", m.twist())
    with pytest.raises(ValueError, match="not a ROS message"):
        robot.publish("status", {"mode": "idle"})


def test_commands_and_status_cross(pair):
    """Every operator command type reaches the robot, and status reaches the operator."""
    robot, operator, _ = pair
    got: dict[str, object] = {}
    cmds = {
        "cmd_legs": m.joint_state(["leg_1", "leg_2"], [1.0, -1.0]),
        "cmd_arm": m.joint_state(["arm_lift", "pan", "tilt"], [0.5, 0.0, -0.2]),
        "cmd_scan": m.scan_command(-1.0, 1.0, 0.3),
        "cmd_mode": m.mode_command("odometry", 1, False),
        "cmd_goal": m.pose_stamped(0.0, "odom", 2.0, 1.0),
    }
    for name in cmds:
        robot.subscribe(name, lambda msg, raw, name=name: got.__setitem__(name, msg))
    operator.subscribe("status", lambda msg, raw: got.__setitem__("status", msg))
    for name, msg in cmds.items():
        assert operator.wait_matched(name, 3.0)
        operator.publish(name, msg)
    assert robot.wait_matched("status", 3.0)
    robot.publish(
        "status", StatusReport(1.0, "idle", last_command="cmd_goal", last_outcome="accepted", outcome_seq=5).to_msg()
    )
    assert _wait(lambda: len(got) == 6)
    assert m.joint_positions(got["cmd_arm"]) == {"arm_lift": 0.5, "pan": 0.0, "tilt": -0.2}
    assert got["cmd_mode"].pose_source == "odometry" and got["cmd_mode"].port_transit == 1
    assert got["status"].outcome_seq == 5 and got["status"].last_outcome == "accepted"


def test_close_is_idempotent_and_final(ns, endpoint):
    bus = Bus.open(ZenohOptions.agent(listen=[endpoint]), ns)
    bus.subscribe("cmd_vel", lambda msg, raw: None)
    bus.declare_latched("robot_description", m.string_msg("<robot/>"))
    bus.publish("odom", m.odometry(0.0, 0, 0, 0))
    bus.close()
    bus.close()
    assert bus.session.is_closed()
    with pytest.raises(WireError, match="closed"):
        bus.publish("odom", m.odometry(0.0, 0, 0, 0))


def test_wait_matched_times_out_without_subscriber(pair):
    robot, _, _ = pair
    t0 = time.monotonic()
    assert robot.wait_matched("gamma", 0.2) is False
    assert 0.15 < time.monotonic() - t0 < 2.0
