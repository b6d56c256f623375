"""A recorded mission opens in the viewers our users have: Foxglove (its own MCAP reader and ROS 2
CDR decoders, run in node from tests/viewers/) and Rerun (the ``rerun`` CLI of rerun-sdk: its MCAP
checker, its MCAP importer and the .rrd it writes, read back). Every count is held against the
Python ``mcap`` reader on the same file.

What Rerun does with the robot (0.47): its MCAP importer takes the URDF from every channel whose
topic contains ``robot_description`` with schema ``std_msgs/msg/String`` (ros2msg) and logs each
link's visual and collision shapes as static entities, each in the coordinate frame named after its
link; it takes no transform from the URDF. The links are placed only by the Transform3D rows it
makes from ``tf`` and ``tf_static`` (one row per transform, on the log-time timeline, ``tf_static``
included), so every link with a shape has to be a child frame there."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from simulated_mission import record_simulated_mission

from robot_agent.model.urdf import build_urdf
from robot_agent.wire import messages as m

pytestmark = pytest.mark.timeout(120)

VIEWERS = Path(__file__).with_name("viewers")
DECODE = VIEWERS / "decode_mission.mjs"
RERUN = Path(sys.executable).with_name("rerun")
NS = "/mirrax"
SECONDS = 16.0  # a 0.6 s dwell, one pan sweep (11 s), then 1 m forward at 0.25 m/s
TELEMETRY = ("odom", "joint_states", "tf", "scan_front", "scan_top", "gamma", "status")
ANSI = re.compile(r"\x1b\[[0-9;]*m")


def run(cmd: list[str], **kw) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, capture_output=True, text=True, timeout=60, **kw)


# --- the mission, as the Python mcap reader sees it -------------------------------------------


@pytest.fixture(scope="module")
def mission(desc, tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("viewers") / "mission.mcap"
    record_simulated_mission(desc, path, SECONDS)
    return path


@pytest.fixture(scope="module")
def in_python(mission) -> dict:
    """Per topic: messages, and (tf, tf_static) transforms, by the Python mcap reader."""
    counts: Counter[str] = Counter()
    transforms: Counter[str] = Counter()
    joint_names: set[tuple[str, ...]] = set()
    encodings: set[tuple[str, str]] = set()
    with mission.open("rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            counts[channel.topic] += 1
            encodings.add((channel.message_encoding, schema.encoding))
            leaf = channel.topic.rsplit("/", 1)[-1]
            if leaf in ("tf", "tf_static"):
                transforms[channel.topic] += len(m.decode(message.data, schema.name).transforms)
            elif leaf == "joint_states":
                joint_names.add(tuple(m.decode(message.data, schema.name).name))
    assert encodings == {("cdr", "ros2msg")}
    assert set(counts) == {f"{NS}/{t}" for t in (*TELEMETRY, "robot_description", "tf_static")}
    assert counts[f"{NS}/robot_description"] == counts[f"{NS}/tf_static"] == 1
    assert len(joint_names) == 1
    return {"counts": counts, "transforms": transforms, "joint_names": next(iter(joint_names))}


@pytest.fixture(scope="module")
def urdf(desc) -> ET.Element:
    return ET.fromstring(build_urdf(desc))


def links(urdf: ET.Element, *, visual: bool = False) -> set[str]:
    return {link.get("name") for link in urdf.iter("link") if not visual or link.find("visual") is not None}


# --- Foxglove ---------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def foxglove(mission) -> dict:
    node = shutil.which("node")
    if node is None:
        pytest.fail("node (Node.js >= 20) is not on PATH: Foxglove's decoders run in it (apt-get install nodejs)")
    major = int(run([node, "--version"]).stdout.strip().lstrip("v").split(".")[0])
    assert major >= 20, f"node {major}: @foxglove/rosmsg2-serialization needs Node.js >= 20"
    for package in json.loads((VIEWERS / "package.json").read_text())["dependencies"]:
        if not (VIEWERS / "node_modules" / package / "package.json").is_file():
            pytest.fail(f"{package} is not installed in {VIEWERS}/node_modules: run "
                        "`npm ci --prefix tests/viewers --ignore-scripts --no-audit --no-fund` (make test does)")
    proc = run([node, str(DECODE), str(mission)])
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout)


def test_foxglove_decodes_every_message_of_every_topic(foxglove, in_python):
    counts = in_python["counts"]
    topics = foxglove["topics"]
    assert foxglove["profile"] == "ros2"
    assert set(topics) == set(counts)
    for topic, t in topics.items():
        assert (t["message_encoding"], t["schema_encoding"]) == ("cdr", "ros2msg"), topic
        assert t["failures"] == 0, (topic, t["first_error"])
        assert t["count"] == t["decoded"] == counts[topic], topic
        assert t["trailing_bytes"] == 0, topic  # the schema in the file reads each payload to its end
        assert t["stamp_backwards"] == 0, topic
    assert foxglove["statistics_message_count"] == sum(counts.values())
    # record by record, CRCs checked, as Foxglove reads a file without its index
    assert foxglove["stream"]["done"] is True
    assert foxglove["stream"]["counts"] == dict(counts)
    assert set(foxglove["attachments"]) == {"robot_description.urdf", "mirrax.toml"}


def test_foxglove_has_the_urdf_and_a_frame_for_every_link(foxglove, desc, urdf):
    assert foxglove["robot_descriptions"] == [build_urdf(desc)]
    named = links(urdf)
    assert len(named) >= 10
    children = set(foxglove["child_frames"]["tf"]) | set(foxglove["child_frames"]["tf_static"])
    assert named <= children, named - children  # every link is placed by tf or tf_static
    assert named <= set(foxglove["frames"]["tf"]) | set(foxglove["frames"]["tf_static"])
    fixed = {j.find("child").get("link") for j in urdf.iter("joint") if j.get("type") == "fixed"}
    assert set(foxglove["child_frames"]["tf_static"]) == fixed


def test_foxglove_sees_the_joints_move(foxglove, in_python):
    joints = foxglove["joint_states"]
    n = in_python["counts"][f"{NS}/joint_states"]
    assert joints["messages"] == n
    assert set(joints["joints"]) == set(in_python["joint_names"])
    assert all(j["samples"] == n for j in joints["joints"].values())
    assert {"pan", "wheel_1", "wheel_2", "wheel_3", "wheel_4"} <= set(joints["moved"])  # the sweep, the drive
    pan = joints["joints"]["pan"]
    assert pan["max"] - pan["min"] > 1.5  # the sweep covers -pi/2..pi/2
    for wheel in ("wheel_1", "wheel_2", "wheel_3", "wheel_4"):
        w = joints["joints"][wheel]
        assert w["max"] - w["min"] > 5.0, wheel  # 1 m of travel turns a wheel several radians
    assert joints["messages_with_changed_positions"] > 0.8 * n


# --- Rerun ------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def rerun_env(tmp_path_factory) -> dict[str, str]:
    """Headless and offline: its own config and data folders, and CI set, which turns off the
    usage analytics the rerun CLI otherwise starts (and would send on later runs) for every command."""
    if not RERUN.is_file():
        pytest.fail(f"{RERUN} is missing: rerun-sdk is one of the test extras (pip install -e '.[test]')")
    home = tmp_path_factory.mktemp("rerun-home")
    return {**os.environ, "CI": "1", "XDG_CONFIG_HOME": str(home / "config"), "XDG_DATA_HOME": str(home / "data"),
            "XDG_CACHE_HOME": str(home / "cache")}


def problems(stderr: str) -> list[str]:
    return [line for line in ANSI.sub("", stderr).splitlines() if re.search(r"\b(WARN|ERROR)\b", line)]


def test_rerun_check_finds_no_row_order_or_timeline_issue(mission, rerun_env, in_python):
    """``rerun mcap check --full`` decodes every payload (the ros2_timestamp timeline from the
    headers too) and says, per topic, whether timelines disagree on row order; it exits 0 either way."""
    proc = run([str(RERUN), "mcap", "check", "--full", str(mission)], env=rerun_env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = ANSI.sub("", proc.stdout)
    assert "ros2_timestamp" in out.split("Timelines:", 1)[1].splitlines()[0]
    rows = out.split("─\n", 1)[1].strip().splitlines()
    status = {}
    for line in rows:
        state, _id, _chunks, topic, issues = line.split(None, 4)
        status[topic] = (state, issues)
    assert set(in_python["counts"]) <= set(status)
    assert {t: s for t, s in status.items() if s != ("ok", "—")} == {}
    assert status[f"{NS}/status"] == ("ok", "—")


@pytest.fixture(scope="module")
def rrd(mission, rerun_env, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("rrd") / "mission.rrd"
    proc = run([str(RERUN), "mcap", "convert", str(mission), "--application-id", "mirrax", "-o", str(out)],
               env=rerun_env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert problems(proc.stderr) == []
    verify = run([str(RERUN), "rrd", "verify", str(out)], env=rerun_env)
    assert verify.returncode == 0, verify.stderr[-3000:]
    assert problems(verify.stderr) == []
    return out


@pytest.fixture(scope="module")
def rerun_entities(rrd) -> dict[str, dict]:
    """Per entity of the converted recording: temporal and static rows, and the values of the
    columns this module looks at (frames, transforms, scalars, text)."""
    import pyarrow as pa
    from rerun.chunk import RrdReader

    reader = RrdReader(rrd)
    assert len(reader.recordings()) == 1
    keep = ("CoordinateFrame:frame", "Transform3D:child_frame", "Transform3D:parent_frame",
            "Transform3D:translation", "Transform3D:quaternion", "Scalars:scalars", "SeriesLines:names",
            "TextDocument:text", "message_log_time")
    entities: dict[str, dict] = defaultdict(lambda: {"rows": 0, "static_rows": 0, "columns": set(),
                                                       "values": defaultdict(list)})
    for chunk in reader.stream():
        e = entities[chunk.entity_path]
        e["rows" if not chunk.is_static else "static_rows"] += chunk.num_rows
        batch = chunk.to_record_batch()
        e["columns"] |= set(batch.schema.names)
        for name in keep:
            if name in batch.schema.names:
                col = batch.column(name)
                if pa.types.is_timestamp(col.type):
                    col = col.cast(pa.int64())
                e["values"][name].extend(col.to_pylist())
    return dict(entities)


def test_rerun_imports_every_message_of_the_mission(rerun_entities, in_python):
    counts, transforms = in_python["counts"], in_python["transforms"]
    for topic, n in counts.items():
        e = rerun_entities[topic]
        expected = transforms[topic] if topic.endswith(("/tf", "/tf_static")) else n
        assert e["rows"] == expected, topic  # one row per message; per transform on tf, tf_static
    assert transforms[f"{NS}/tf"] > counts[f"{NS}/tf"]
    for name in ("odom", "scan_front", "scan_top", "gamma", "status"):  # as ROS 2 structs, decoded
        assert any(c.endswith(":message") for c in rerun_entities[f"{NS}/{name}"]["columns"]), name
    n = counts[f"{NS}/joint_states"]
    position = rerun_entities[f"{NS}/joint_states/position"]
    assert position["rows"] == n
    assert all(len(s) == len(in_python["joint_names"]) for s in position["values"]["Scalars:scalars"])
    assert {tuple(names) for names in position["values"]["SeriesLines:names"]} == {in_python["joint_names"]}


def test_rerun_draws_the_urdf_on_tf_and_tf_static(rerun_entities, in_python, desc, urdf):
    text = rerun_entities[f"{NS}/robot_description"]["values"]["TextDocument:text"]
    assert text == [[build_urdf(desc)]]
    # the shapes: one static entity per link with a visual, in that link's frame
    visuals = {path: e for path, e in rerun_entities.items() if path.startswith(f"{NS}/visual_geometries/")}
    frames = {}
    for path, e in visuals.items():
        assert e["rows"] == 0 and e["static_rows"] > 0, path
        (frame,) = {f for row in e["values"]["CoordinateFrame:frame"] for f in row}
        frames[path] = frame
        assert path.startswith(f"{NS}/visual_geometries/{frame}/"), path
    assert set(frames.values()) == links(urdf, visual=True)
    # no transform from the URDF: only the tf and tf_static entities carry any
    with_transforms = {p for p, e in rerun_entities.items() if "Transform3D:child_frame" in e["columns"]}
    assert with_transforms == {f"{NS}/tf", f"{NS}/tf_static"}
    tf, static = rerun_entities[f"{NS}/tf"]["values"], rerun_entities[f"{NS}/tf_static"]["values"]
    children = {c for row in tf["Transform3D:child_frame"] + static["Transform3D:child_frame"] for c in row}
    assert links(urdf) <= children, links(urdf) - children  # so every shape is placed
    # tf_static is on the timeline, not static: it has to come no later than the first tf
    assert max(static["message_log_time"]) <= min(tf["message_log_time"])
    # on the mission's own clock (the recorder stamps them with it): right before, not days away
    assert min(tf["message_log_time"]) - max(static["message_log_time"]) < 1e9
    # and the robot moves in it: base_link drives about 1 m, the pan turns
    child = [row[0] for row in tf["Transform3D:child_frame"]]
    base = np.array([row[0] for c, row in zip(child, tf["Transform3D:translation"]) if c == "base_link"])
    assert len(base) == in_python["counts"][f"{NS}/tf"]
    assert np.linalg.norm(base - base[0], axis=1).max() > 0.7
    pan = {tuple(np.round(row[0], 4)) for c, row in zip(child, tf["Transform3D:quaternion"]) if c == "pan_link"}
    assert len(pan) > 20
