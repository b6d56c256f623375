"""The TF tree as robot_state_publisher gives it: every URDF link placed from odom through tf (the
moving joints, with every joint state) and tf_static (the fixed joints, latched), on the wire and
in a recorded mission, where a ROS 2 viewer finds robot_description and tf_static in every part."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import Reader as RosbagsReader
from rosbags.rosbag2.metadata import dump_qos_v9, parse_qos
from rosbags.typesys import Stores, get_typestore
from ruamel.yaml import YAML
from simulated_mission import CaptureWire
from test_frames_urdf import urdf_fk

from groundstation.recording.reader import read_messages
from groundstation.recording.writer import MissionMetadata, MissionRecorder, offered_qos_profiles
from robot_agent.agent import telemetry
from robot_agent.agent.clock import SimClock
from robot_agent.agent.loop import Agent
from robot_agent.agent.robot import JOINT_NAMES
from robot_agent.agent.simulated import SimulatedMirrax
from robot_agent.model import frames
from robot_agent.model.tf_tree import (
    MAP_FRAME,
    ODOM_FRAME,
    ROOT_LINK,
    TRUTH_FRAME,
    LinkTransform,
    fixed_transforms,
    joint_tree,
    joint_tree_from_urdf,
    moving_transforms,
)
from robot_agent.model.urdf import build_urdf
from robot_agent.sim.world import load_world
from robot_agent.wire import messages as m
from robot_agent.wire.keys import TOPICS

NS = "tftree"
POSES = [
    frames.JointPositions(),
    frames.JointPositions(leg_1=1.2, leg_2=-0.4, arm_lift=0.9, pan=0.7, tilt=-0.3),
    frames.JointPositions(leg_1=math.pi / 2, leg_2=-math.pi / 2, arm_lift=0.0, pan=-2.0, tilt=0.5),
]
WHEEL_ANGLES = (0.3, -1.7, 2.9, 12.0)


def positions_of(q: frames.JointPositions, wheels=WHEEL_ANGLES) -> dict[str, float]:
    """joint name -> position, as one joint_states message carries them."""
    return dict(zip(JOINT_NAMES, [*wheels, q.leg_1, q.leg_2, q.arm_lift, q.pan, q.tilt], strict=True))


def chain(edges: list[tuple[str, str, np.ndarray]], root: str) -> dict[str, np.ndarray]:
    """Pose of every frame reachable from ``root`` by composing (parent, child, transform) edges."""
    children = defaultdict(list)
    for parent, child, t in edges:
        children[parent].append((child, t))
    poses = {root: np.eye(4)}
    todo = [root]
    while todo:
        parent = todo.pop()
        for child, t in children[parent]:
            poses[child] = poses[parent] @ t
            todo.append(child)
    return poses


def edges_of(transforms: list[LinkTransform]) -> list[tuple[str, str, np.ndarray]]:
    return [(t.parent, t.child, t.matrix) for t in transforms]


def urdf_links(urdf: str) -> set[str]:
    return {link.get("name") for link in ET.fromstring(urdf).findall("link")}


def tf_edges(msg) -> list[tuple[str, str, np.ndarray]]:
    """(parent, child, 4x4) of every transform in a tf2_msgs/TFMessage."""
    out = []
    for ts in msg.transforms:
        tr, q = ts.transform.translation, ts.transform.rotation
        matrix = frames.transform(frames.rotation_from_quaternion(np.array([q.x, q.y, q.z, q.w])), (tr.x, tr.y, tr.z))
        out.append((ts.header.frame_id, ts.child_frame_id, matrix))
    return out


# --- the model ------------------------------------------------------------------------------


@pytest.mark.parametrize("q", POSES)
def test_the_chain_of_joint_transforms_is_the_urdf(desc, q):
    """Every link's pose from the chain of moving and fixed transforms equals an independent FK of the URDF."""
    urdf = build_urdf(desc)
    tree = joint_tree(desc)
    positions = positions_of(q)
    poses = chain(edges_of(moving_transforms(tree, positions) + fixed_transforms(tree)), ROOT_LINK)
    fk = urdf_fk(urdf, positions)
    assert set(poses) == urdf_links(urdf) == set(fk)
    for link, pose in poses.items():
        np.testing.assert_allclose(pose, fk[link], atol=1e-9, err_msg=link)
    for name, t in frames.sensor_frames_in_base(desc, q).items():  # and the frames the sensors use
        np.testing.assert_allclose(poses[name], t, atol=1e-9, err_msg=name)


def test_each_joint_is_in_one_of_tf_and_tf_static_and_each_link_has_one_parent(desc):
    urdf = build_urdf(desc)
    root = ET.fromstring(urdf)
    tree = joint_tree(desc)
    moving = moving_transforms(tree, positions_of(POSES[1]))
    fixed = fixed_transforms(tree)
    kinds = {j.get("name"): j.get("type") for j in root.findall("joint")}
    assert {t.joint for t in moving} == {n for n, k in kinds.items() if k != "fixed"}  # arm_level (mimic) too
    assert {t.joint for t in fixed} == {n for n, k in kinds.items() if k == "fixed"}
    children = [t.child for t in moving + fixed]
    assert len(children) == len(set(children)) == len(urdf_links(urdf)) - 1  # all but the root, once each
    assert ROOT_LINK not in children


def test_the_mimic_joint_follows_its_rule(desc):
    tree = joint_tree(desc)
    q = POSES[1]
    level = next(t for t in moving_transforms(tree, positions_of(q)) if t.joint == "arm_level")
    mimic = next(j for j in tree if j.name == "arm_level").mimic
    assert mimic is not None and mimic.joint == "arm_lift"
    rule = next(j for j in tree if j.name == "arm_level").at(mimic.multiplier * q.arm_lift + mimic.offset)
    np.testing.assert_allclose(level.matrix, rule, atol=1e-12)
    # the parallel linkage keeps the pan axis vertical: lever and level rotations cancel
    poses = chain(edges_of(moving_transforms(tree, positions_of(q))), ROOT_LINK)
    np.testing.assert_allclose(poses["pan_base"][:3, :3], np.eye(3), atol=1e-12)


def test_missing_joint_positions_are_named(desc):
    positions = positions_of(POSES[0])
    del positions["tilt"], positions["arm_lift"]
    with pytest.raises(ValueError, match="arm_lift, tilt"):
        moving_transforms(joint_tree(desc), positions)


def test_the_urdf_reads_back_as_the_same_tree(desc):
    parsed = joint_tree_from_urdf(build_urdf(desc))
    tree = joint_tree(desc)
    assert [(j.name, j.kind, j.parent, j.child, j.mimic) for j in parsed] == [
        (j.name, j.kind, j.parent, j.child, j.mimic) for j in tree]
    for a, b in zip(parsed, tree, strict=True):
        np.testing.assert_allclose(a.origin(), b.origin(), atol=1e-10, err_msg=a.name)
        if b.axis is not None:
            np.testing.assert_allclose(a.axis, b.axis, err_msg=a.name)
    zero_axis = ('<robot><joint name="z" type="revolute"><parent link="a"/><child link="b"/>'
                 '<axis xyz="0 0 0"/></joint></robot>')
    for bad in ("<robot", "<model/>", '<robot><joint name="z" type="prismatic"/></robot>', zero_axis):
        with pytest.raises(ValueError):
            joint_tree_from_urdf(bad)


# --- the agent's telemetry ------------------------------------------------------------------


def test_tf_carries_map_odom_base_and_the_moving_joints_tf_static_the_fixed(desc):
    q = POSES[1]
    x = np.array([0.4, -0.2, 0.8, q.leg_1, q.leg_2])  # the pose in the map
    correction = np.array([0.05, -0.03, 0.02])  # map -> odom
    msgs = dict(telemetry.state_messages(desc, 12.5, x, correction, (0.0, 0.0, 0.0), q, WHEEL_ANGLES,
                                         [0.0] * len(JOINT_NAMES)))
    static = telemetry.static_tf_message(desc, 12.5)
    tree = joint_tree(desc)
    tf = tf_edges(msgs["tf"])
    assert [(p, c) for p, c, _ in tf] == [(MAP_FRAME, ODOM_FRAME), (ODOM_FRAME, ROOT_LINK)] + [
        (t.parent, t.child) for t in moving_transforms(tree, positions_of(q))]
    assert [(p, c) for p, c, _ in tf_edges(static)] == [(t.parent, t.child) for t in fixed_transforms(tree)]
    assert {ts.header.stamp.sec + ts.header.stamp.nanosec * 1e-9 for ts in msgs["tf"].transforms} == {12.5}
    poses = chain(tf + tf_edges(static), MAP_FRAME)
    assert set(poses) == urdf_links(build_urdf(desc)) | {MAP_FRAME, ODOM_FRAME}
    planar_correction = frames.transform(frames.rot_z(correction[2]), (correction[0], correction[1], 0.0))
    np.testing.assert_allclose(poses[ODOM_FRAME], planar_correction, atol=1e-12)
    np.testing.assert_allclose(poses[ROOT_LINK], frames.base_in_odom(desc, *x[:3]), atol=1e-12)
    odom = msgs["odom"]
    assert odom.header.frame_id == MAP_FRAME and odom.pose.pose.position.x == x[0]
    for name, t in frames.sensor_frames_in_base(desc, q).items():
        np.testing.assert_allclose(poses[name], frames.base_in_odom(desc, *x[:3]) @ t, atol=1e-9, err_msg=name)


# --- a recorded mission ---------------------------------------------------------------------


@pytest.fixture(scope="module")
def mission(desc, tmp_path_factory) -> tuple[MissionRecorder, Path]:
    """A simulated mission that moves every joint (legs, lift, tilt, a pan sweep, driving), recorded
    in parts small enough that it rotates several times."""
    path = tmp_path_factory.mktemp("tf") / "mission.mcap"
    meta = MissionMetadata("MIRRAX", operator="test", site="cell", namespace=NS, robot_description=build_urdf(desc))
    clock = SimClock(start=1_800_000_000.0)
    recorder = MissionRecorder(path, meta, rotate_bytes=60_000, clock_ns=lambda: round(clock.now() * 1e9))
    sim = SimulatedMirrax(desc, load_world(None, desc), clock.now, seed=1)
    agent = Agent(desc, sim.robot, clock, wire=CaptureWire(recorder))  # type: ignore[arg-type]
    try:
        agent.run_for(0.6)
        agent.submit("cmd_legs", m.joint_state(["leg_1", "leg_2"], [0.5, -0.4]))
        agent.submit("cmd_arm", m.joint_state(["arm_lift", "tilt"], [0.6, 0.25]))
        for _ in range(6):
            agent.run_for(0.5)
            recorder.flush()  # chunks reach the file, so its size can call for the next part
        agent.submit("cmd_scan", m.scan_command(-0.8, 0.8, 1.0))
        for _ in range(4):
            agent.run_for(0.5)
            recorder.flush()
        for _ in range(20):
            agent.submit("cmd_vel", m.twist(0.2, 0.05, 0.1))
            agent.run_for(0.05)
        recorder.flush()
    finally:
        recorder.close()
    return recorder, path


def decoded(path: Path):
    """(topic name, message) of every message in the file, in file order."""
    return [(rec.topic.rsplit("/", 1)[-1], m.decode(rec.data, rec.msgtype)) for rec in read_messages(path)]


def test_every_part_starts_with_robot_description_and_tf_static(mission, desc):
    recorder, _path = mission
    assert len(recorder.paths) >= 3
    urdf = build_urdf(desc)
    for part in recorder.paths:
        msgs = decoded(part)
        assert [name for name, _ in msgs[:2]] == ["robot_description", "tf_static"], part.name
        assert msgs[0][1].data == urdf
        # as the model gives them (from the file's own URDF, numbers from the description)
        static = tf_edges(msgs[1][1])
        expected = fixed_transforms(joint_tree(desc))
        assert [(p, c) for p, c, _ in static] == [(t.parent, t.child) for t in expected]
        for (_p, child, t), e in zip(static, expected, strict=True):
            np.testing.assert_allclose(t, e.matrix, atol=1e-9, err_msg=child)
        # stamped no later than the part's first telemetry, so a viewer has them from the start
        first_tf = next(msg for name, msg in msgs if name == "tf")
        assert m.header_stamp_s(msgs[1][1].transforms[0]) <= m.header_stamp_s(first_tf.transforms[0])


def test_every_link_of_the_recorded_urdf_hangs_from_map(mission):
    recorder, _path = mission
    for part in recorder.paths:
        msgs = decoded(part)
        urdf = next(msg.data for name, msg in msgs if name == "robot_description")
        static = tf_edges(next(msg for name, msg in msgs if name == "tf_static"))
        links = urdf_links(urdf)
        for msg in (msg for name, msg in msgs if name == "tf"):
            edges = tf_edges(msg) + static
            named = {p for p, _c, _t in edges} | {c for _p, c, _t in edges}
            assert named - {MAP_FRAME, ODOM_FRAME, TRUTH_FRAME} <= links  # the URDF names every frame but those
            children = [c for _p, c, _t in edges]
            assert len(children) == len(set(children))  # one parent each, across both topics
            assert set(chain(edges, MAP_FRAME)) == links | {MAP_FRAME, ODOM_FRAME, TRUTH_FRAME}  # simulated: truth


def test_recorded_transforms_are_the_model_at_the_recorded_joint_states(mission, desc):
    recorder, path = mission
    msgs = [msg for part in recorder.paths for msg in decoded(part)]
    joint_states = {m.header_stamp_s(msg): msg for name, msg in msgs if name == "joint_states"}
    tree = joint_tree(desc)
    links = urdf_links(build_urdf(desc))
    checked = 0
    moved: set[str] = set()
    for name, msg in msgs:
        if name != "tf":
            continue
        js = joint_states[m.header_stamp_s(msg.transforms[0])]
        positions = dict(zip(js.name, js.position, strict=True))
        recorded = {c: (p, t) for p, c, t in tf_edges(msg)}
        expected = moving_transforms(tree, positions)
        assert set(recorded) == {ODOM_FRAME, ROOT_LINK, TRUTH_FRAME} | {t.child for t in expected}
        for t in expected:
            parent, matrix = recorded[t.child]
            assert parent == t.parent
            np.testing.assert_allclose(matrix, t.matrix, atol=1e-9, err_msg=t.child)
        # and the whole tree at these joint states is the URDF's own forward kinematics
        fk = urdf_fk(build_urdf(desc), positions)
        poses = chain(edges_of(expected + fixed_transforms(tree)), ROOT_LINK)
        for link in links:
            np.testing.assert_allclose(poses[link], fk[link], atol=1e-9, err_msg=link)
        moved |= {j for j, v in positions.items() if abs(v) > 0.05}
        checked += 1
    assert checked > 100
    assert moved >= {"leg_1", "leg_2", "arm_lift", "pan", "tilt", "wheel_1"}  # the mission moved them


def test_rosbags_reads_the_latched_topics_with_transient_local_durability(mission, desc):
    recorder, _path = mission
    store = get_typestore(Stores.ROS2_HUMBLE)  # ROS's own definitions, not ours
    part = recorder.paths[-1]
    with RosbagsReader(part) as bag:
        conns = {c.topic: c for c in bag.connections}
        for topic in ("robot_description", "tf_static"):
            (qos,) = conns[f"/{NS}/{topic}"].ext.offered_qos_profiles
            assert qos.durability is QosDurability.TRANSIENT_LOCAL and qos.reliability is QosReliability.RELIABLE
        (qos,) = conns[f"/{NS}/tf"].ext.offered_qos_profiles
        assert qos.durability is QosDurability.VOLATILE
        got = {}
        for conn, _t, raw in bag.messages(connections=[conns[f"/{NS}/robot_description"], conns[f"/{NS}/tf_static"]]):
            got.setdefault(conn.topic, store.deserialize_cdr(raw, conn.msgtype))
    assert got[f"/{NS}/robot_description"].data == build_urdf(desc)
    assert [t.child_frame_id for t in got[f"/{NS}/tf_static"].transforms] == [
        t.child for t in fixed_transforms(joint_tree(desc))]


def test_offered_qos_is_rosbag2s_yaml(mission):
    """The YAML is what rosbags writes for rosbag2's format 9 (the mcap reader sees the same on every channel)."""
    unspecified = QosTime(0, 0)

    def profile(durability: QosDurability, depth: int) -> Qos:
        return Qos(QosHistory.KEEP_LAST, depth, QosReliability.RELIABLE, durability, unspecified,
                   unspecified, QosLiveliness.AUTOMATIC, unspecified, False)

    for latched, expected in ((True, profile(QosDurability.TRANSIENT_LOCAL, 1)),
                              (False, profile(QosDurability.VOLATILE, 10))):
        text = offered_qos_profiles(latched)
        assert YAML(typ="safe").load(text) == dump_qos_v9([expected])  # rosbag2's layout, field for field
        assert parse_qos(text) == [expected]
    recorder, _path = mission
    with recorder.paths[0].open("rb") as f:
        channels = make_reader(f).get_summary().channels.values()
        for ch in channels:
            latched = TOPICS[ch.topic.rsplit("/", 1)[-1]].latched
            assert ch.metadata == {"offered_qos_profiles": offered_qos_profiles(latched)}, ch.topic


def test_a_recording_begun_before_the_robot_opens_later_parts_with_what_the_robot_sent(desc, tmp_path):
    """No URDF when the recording began: the first part has no latched topics of its own, and
    the next parts open with the robot_description and tf_static the robot published since."""
    rec = MissionRecorder(tmp_path / "m.mcap", MissionMetadata("MIRRAX", namespace="rec"), rotate_bytes=20_000)
    urdf = m.encode(m.string_msg(build_urdf(desc)))
    static = m.encode(telemetry.static_tf_message(desc, 1.0))
    rec.write("robot_description", urdf)
    rec.write("tf_static", static)
    payload = bytes(range(256)) * 40
    while len(rec.paths) < 3:
        rec.write("cmd_vel", payload)
        rec.flush()
    rec.close()
    first = [msg.topic for msg in read_messages(rec.paths[0])][:2]
    assert first == ["/rec/robot_description", "/rec/tf_static"]  # as heard, not as opened
    for part in rec.paths[1:]:
        head = list(read_messages(part))[:2]
        assert [(h.topic, h.data) for h in head] == [("/rec/robot_description", urdf), ("/rec/tf_static", static)]
