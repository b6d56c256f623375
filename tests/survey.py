"""The survey, flown through the real commands, and the figures of what it mapped (bench/bench_survey.py;
tests may use the pieces).

- :func:`surface_distances`: each point's distance (m) to the nearest surface of the world's solids
  and its floor (Open3D ``RaycastingScene.compute_distance``), :func:`cloud_figures` of them.
- :class:`SurveyDriver`: a Zenoh client of the agent that flies the survey as an operator would:
  the port-transit assistant (``cmd_mode`` assist), then go-to-goal stops (``cmd_goal``) each with a
  stop-and-scan sweep (``cmd_scan``), waiting on what the robot reports, with deadlines in the
  robot's own (simulated) seconds.
- :func:`run_survey`: one whole run: ``mirrax agent --sim``, ``mirrax record``, the driver, then
  ``mirrax export`` of the recording.

Frames: the agent's published pose (the ``odom`` topic, in its map frame) starts at the world's
start pose, so that frame and the world frame F_I coincide and the exported cloud is compared to
the meshes as it is (no alignment). Goals are sent in frame "" (the published pose's frame).
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from robot_agent.sim.world import World
from robot_agent.wire import messages as m
from robot_agent.wire.session import Bus, ZenohOptions, free_tcp_port
from robot_agent.wire.status import StatusReport

ROOT = Path(__file__).resolve().parents[1]
DEG = math.pi / 180
BEYOND_M = 0.10  # "points beyond 10 cm"
# The tf child frame carrying the simulator's true base pose (map -> base_link_truth, simulation only).
TRUTH_FRAME = "base_link_truth"

Say = Callable[[str], None]


# --------------------------------------------------------------------------- cloud against the world


def surface_distances(points: np.ndarray, world: World) -> np.ndarray:
    """(N,) distance (m) from each point to the nearest surface of the world's solids or its floor."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    for solid in world.all_solids():  # the file's solids, then the floor slab under z = 0
        scene.add_triangles(o3d.core.Tensor(np.ascontiguousarray(solid.mesh.vertices, dtype=np.float32)),
                            o3d.core.Tensor(np.ascontiguousarray(solid.mesh.faces, dtype=np.uint32)))
    pts = np.ascontiguousarray(np.asarray(points, dtype=np.float32).reshape(-1, 3))
    if len(pts) == 0:
        return np.zeros(0)
    return scene.compute_distance(o3d.core.Tensor(pts)).numpy().astype(np.float64)


@dataclass(frozen=True)
class CloudFigures:
    points: int
    p50_m: float
    p95_m: float
    beyond_pct: float  # % of points farther than BEYOND_M from every surface


def cloud_figures(distances: np.ndarray) -> CloudFigures:
    d = np.asarray(distances, dtype=float)
    if len(d) == 0:
        return CloudFigures(0, math.nan, math.nan, math.nan)
    return CloudFigures(len(d), float(np.percentile(d, 50)), float(np.percentile(d, 95)),
                        100.0 * float(np.mean(d > BEYOND_M)))


def load_cloud(path: Path) -> np.ndarray:
    import open3d as o3d

    return np.asarray(o3d.io.read_point_cloud(str(path)).points)


# --------------------------------------------------------------------------- the driver


@dataclass(frozen=True)
class Stop:
    x: float
    y: float
    yaw_deg: float


# Inside the default cell (robot_agent/sim/world_builder.py): along the middle, clear of the boxes,
# drums and the lead shield, with room to turn the 1.36 m long robot at U.
# "straight" (the default) drives on along the port's axis, facing the back wall; "turns" turns in
# place at the third and fourth stops (90 and 180 deg: the cell's side and the port wall), where
# wheel slip under-rotates the robot and odometry's heading drifts.
ROUTES: dict[str, tuple[Stop, ...]] = {
    "turns": (Stop(1.6, 0.0, 0.0), Stop(2.6, 0.0, 0.0), Stop(2.6, 0.0, 90.0), Stop(2.0, 0.0, 180.0)),
    "straight": (Stop(1.4, 0.0, 0.0), Stop(2.0, 0.0, 0.0), Stop(2.6, 0.0, 0.0), Stop(3.0, 0.0, 0.0)),
}
DEFAULT_STOPS = ROUTES["straight"]
# The station's default sweep (groundstation/panel.py): -90 to 90 deg at 15 deg/s.
SWEEP = (-90 * DEG, 90 * DEG, 15 * DEG)


class SurveyError(RuntimeError):
    """The survey could not go on (the robot refused, faulted, stopped answering or the transit failed)."""


class SurveyDriver:
    """What the robot reports (status, odom, joint_states, tf) and the commands the survey sends."""

    def __init__(self, endpoint: str, ns: str, *, wait_s: float = 120.0, say: Say = print,
                 alive: Callable[[], bool] = lambda: True, wall_limit_s: float = 900.0) -> None:
        self.say = say
        self.alive = alive
        self.wall_limit_s = wall_limit_s  # the longest any one wait may take on the wall clock
        self.lock = threading.Lock()
        self.status: StatusReport | None = None
        self.odom: list[tuple[float, float, float, float]] = []  # (stamp, x, y, yaw): the agent's estimate
        self.truth: list[tuple[float, float, float, float]] = []  # the same, of TRUTH_FRAME on tf
        self.pan = math.nan
        self.robot_now = -math.inf  # the newest stamp heard
        self.bus = Bus.open(ZenohOptions.tool(connect=[endpoint]), ns, wait_s=wait_s)
        self._matched: set[str] = set()
        self.bus.subscribe("status", self._on_status)
        self.bus.subscribe("odom", self._on_odom)
        self.bus.subscribe("joint_states", self._on_joints)
        self.bus.subscribe("tf", self._on_tf)

    def close(self) -> None:
        self.bus.close()

    # -- what the robot says ----------------------------------------------------------------------

    def _on_status(self, msg, _raw) -> None:  # noqa: ANN001
        st = StatusReport.from_msg(msg)
        with self.lock:
            self.status = st
            self.robot_now = max(self.robot_now, st.stamp)

    def _on_odom(self, msg, _raw) -> None:  # noqa: ANN001
        stamp = m.header_stamp_s(msg)
        with self.lock:
            self.odom.append((stamp, *m.odometry_to_pose2d(msg)))
            self.robot_now = max(self.robot_now, stamp)

    def _on_joints(self, msg, _raw) -> None:  # noqa: ANN001
        pan = m.joint_positions(msg).get("pan")
        if pan is not None:
            with self.lock:
                self.pan = pan

    def _on_tf(self, msg, _raw) -> None:  # noqa: ANN001
        for t in msg.transforms:
            if t.child_frame_id == TRUTH_FRAME:
                tr = t.transform.translation
                with self.lock:
                    self.truth.append((m.header_stamp_s(t), tr.x, tr.y, m.yaw_from_quaternion(t.transform.rotation)))

    def pose(self) -> tuple[float, float, float]:
        with self.lock:
            return self.odom[-1][1:] if self.odom else (math.nan, math.nan, math.nan)

    def estimate_track(self) -> np.ndarray:
        with self.lock:
            return np.array(self.odom, dtype=float).reshape(-1, 4)

    def truth_track(self) -> np.ndarray:
        with self.lock:
            return np.array(self.truth, dtype=float).reshape(-1, 4)

    # -- waiting ----------------------------------------------------------------------------------

    def wait(self, pred: Callable[[], object], robot_s: float, what: str, step: float = 0.02) -> object:
        """``pred()`` once truthy; SurveyError after ``robot_s`` of the robot's clock (or the wall limit,
        or if the agent process dies)."""
        wall_end = time.monotonic() + self.wall_limit_s
        start = self.robot_now
        while True:
            got = pred()
            if got:
                return got
            if not self.alive():
                raise SurveyError(f"the agent exited while waiting for {what}")
            late = self.robot_now - start > robot_s if math.isfinite(start) else False
            if late or time.monotonic() > wall_end:
                st = self.status
                said = (f"mode {st.mode}, {st.assist_step or 'no assist'}, faults {list(st.faults)}" if st
                        else "no status")
                raise SurveyError(f"{what}: not within {robot_s:g} s of robot time ({said})")
            time.sleep(step)

    def wait_ready(self, robot_s: float = 120.0) -> None:
        wall_end = time.monotonic() + robot_s  # the robot's clock is not known until it is heard
        while not (self.status is not None and self.odom and math.isfinite(self.pan)):
            if not self.alive() or time.monotonic() > wall_end:
                raise SurveyError("no status, odom and joint_states from the agent")
            time.sleep(0.05)

    def send(self, topic: str, msg) -> str:  # noqa: ANN001
        """Publish one command and return its outcome as the robot's status reports it."""
        if topic not in self._matched:
            if not self.bus.wait_matched(topic, timeout=30.0):
                raise SurveyError(f"nobody subscribes to {topic}")
            self._matched.add(topic)
        seq = self.status.outcome_seq if self.status else 0
        self.bus.publish(topic, msg)
        st = self.wait(lambda: (s := self.status) and s.outcome_seq > seq and s.last_command == topic and s,
                       10.0, f"the outcome of {topic}")
        return st.last_outcome  # type: ignore[union-attr]

    def _mode(self) -> str:
        return self.status.mode if self.status else ""

    def _faults(self) -> list[str]:
        return list(self.status.faults) if self.status else []

    # -- the survey's steps -----------------------------------------------------------------------

    def transit(self, limit_s: float = 180.0) -> str:
        """Run the port-transit assistant to its end; its last step ("done: ..." when it passed)."""
        self.wait(lambda: self._mode() == "idle", 30.0, "the robot idle before the transit")
        out = self.send("cmd_mode", m.mode_command(assist=m.TRANSIT_PORT))
        if out != "accepted":
            raise SurveyError(f"transit port refused: {out}")
        t0 = self.robot_now
        shown = [""]

        def ended() -> bool:
            st = self.status
            step = st.assist_step.split(":")[0] if st else ""
            if step and step != shown[0]:
                shown[0] = step
                self.say(f"    transit: {step} (t+{self.robot_now - t0:.1f} s)")
            return st is not None and st.assist == m.TRANSIT_PORT and not st.assist_active

        self.wait(ended, limit_s, "the port transit to end")
        step = self.status.assist_step  # type: ignore[union-attr]
        self.say(f"    transit ended after {self.robot_now - t0:.1f} s robot time: {step}")
        return step

    def goto(self, stop: Stop, limit_s: float = 90.0) -> str:
        """Go to ``stop`` (a goal in the pose's frame) and wait until the robot is idle there; how it ended."""
        yaw = stop.yaw_deg * DEG
        # frame "": the frame the published pose is in (odom before the map frame came, map since)
        out = self.send("cmd_goal", m.pose_stamped(0.0, "", stop.x, stop.y, 0.0, yaw))
        if out != "accepted":
            raise SurveyError(f"goal ({stop.x}, {stop.y}, {stop.yaw_deg} deg) refused: {out}")
        t0 = self.robot_now
        seen = [False]

        def arrived() -> bool:
            mode = self._mode()
            seen[0] |= mode in ("driving", "settling")
            if any("collision" in f or "contact" in f for f in self._faults()):
                raise SurveyError(f"on the way to ({stop.x}, {stop.y}): {self._faults()}")
            st = self.status
            if st and st.last_command == "cmd_goal" and "abandoned" in st.last_outcome:
                raise SurveyError(f"on the way to ({stop.x}, {stop.y}): {st.last_outcome}")
            return mode == "idle" and (seen[0] or self.robot_now - t0 > 5.0)

        self.wait(arrived, limit_s, f"the robot at ({stop.x}, {stop.y}, {stop.yaw_deg:g} deg)")
        x, y, th = self.pose()
        off = math.hypot(x - stop.x, y - stop.y)
        dyaw = math.degrees(math.remainder(th - yaw, math.tau))
        return f"at ({x:.3f}, {y:.3f}, {math.degrees(th):.1f} deg), {100 * off:.1f} cm / {dyaw:.1f} deg from the goal"

    def sweep(self, pan_from: float, pan_to: float, rate: float) -> float:
        """A stop-and-scan sweep to its end (out to pan_from, across to pan_to, back); robot seconds it took."""
        pan0 = self.pan
        out = self.send("cmd_scan", m.scan_command(pan_from, pan_to, rate))
        if out != "accepted":
            raise SurveyError(f"scan refused: {out}")
        t0 = self.robot_now
        span = (abs(pan_from - pan0) + abs(pan_to - pan_from) + abs(pan0 - pan_to)) / rate
        tol = 2 * DEG
        for target, what in ((pan_from, "the sweep's start"), (pan_to, "the sweep's end")):
            self.wait(lambda t=target: abs(self.pan - t) < tol, span + 10.0, f"the pan at {what}")
        last = [self.pan, self.robot_now]

        def at_rest() -> bool:  # back where it was, and still for 0.3 s of robot time
            if abs(self.pan - last[0]) > 0.1 * DEG:
                last[:] = [self.pan, self.robot_now]
            return abs(self.pan - pan0) < tol and self.robot_now - last[1] > 0.3 and self._mode() == "idle"

        self.wait(at_rest, span + 10.0, "the pan back at rest")
        return self.robot_now - t0

    def truth_by_switching(self) -> tuple[tuple[float, float, float], tuple[float, float, float]] | None:
        """(estimate, truth) of the resting robot's pose: the estimate, then ground truth selected as the
        pose source (cmd_mode) and the next odom read. Changes the pose source: only at the end."""
        if self.status is not None and self.status.pose_source == "ground_truth":
            return None
        est = self.pose()
        out = self.send("cmd_mode", m.mode_command(pose_source="ground_truth"))
        if out != "accepted":
            self.say(f"    no truth at the end: {out}")
            return None
        t0 = self.robot_now
        n0 = len(self.odom)
        self.wait(lambda: len(self.odom) > n0 and self.odom[-1][0] > t0, 10.0, "odom after the switch")
        return est, self.pose()


# --------------------------------------------------------------------------- one whole run


@dataclass
class SurveyRun:
    source: str
    ok: bool = False
    refused: str = ""  # the agent would not start with this pose source
    failed: str = ""  # what ended the survey early
    transit: str = ""
    stops: list[str] = field(default_factory=list)
    cloud: Path | None = None
    estimate: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    truth: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    end_pose: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None
    robot_s: float = 0.0  # robot (simulated) seconds from the transit's start to the last sweep's end
    wall_s: dict[str, float] = field(default_factory=dict)  # survey, export, total


def _start(args: list[str], log: Path) -> subprocess.Popen:
    with log.open("wb") as f:  # the child keeps its own descriptor
        return subprocess.Popen([sys.executable, "-m", "mirrax.cli", *args], cwd=ROOT, stdout=f,
                                stderr=subprocess.STDOUT, env={**os.environ, "PYTHONUNBUFFERED": "1"})


def _stop(proc: subprocess.Popen, timeout: float = 30.0) -> int:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return proc.returncode


def _wait_line(proc: subprocess.Popen, log: Path, text: str, timeout: float) -> bool:
    """True once ``text`` is in the log; False if the process exits first or the timeout passes."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if text in log.read_text(errors="replace"):
            return True
        if proc.poll() is not None:
            return False
        time.sleep(0.05)
    return False


def _last_line(log: Path) -> str:
    lines = [ln.strip() for ln in log.read_text(errors="replace").replace("\r", "\n").splitlines() if ln.strip()]
    return lines[-1] if lines else "(no output)"


def run_survey(source: str, out_dir: Path, *, slip: float = 0.05, noise: float = 0.02, seed: int = 0,
               time_scale: float = 1.0, stops: tuple[Stop, ...] = DEFAULT_STOPS,
               sweep: tuple[float, float, float] = SWEEP, say: Say = print) -> SurveyRun:
    """The survey with ``--pose-source source``: agent, recorder and driver, then the export to
    ``out_dir/<source>.ply``. A refusal or a failure is in the result, not raised."""
    run = SurveyRun(source)
    out_dir.mkdir(parents=True, exist_ok=True)
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    ns = f"survey_{source}_{os.getpid()}"
    mission, cloud = out_dir / f"{source}.mcap", out_dir / f"{source}.ply"
    agent_log, rec_log = out_dir / f"{source}.agent.log", out_dir / f"{source}.record.log"
    for p in (mission, cloud):
        p.unlink(missing_ok=True)
    t_start = time.monotonic()
    agent = _start(["agent", "--sim", "--slip", str(slip), "--odometry-noise", str(noise), "--seed", str(seed),
                    "--pose-source", source, "--time-scale", str(time_scale), "--listen", endpoint, "--ns", ns],
                   agent_log)
    recorder: subprocess.Popen | None = None
    driver: SurveyDriver | None = None
    try:
        if not _wait_line(agent, agent_log, "mirrax agent: simulated robot on", 120.0):
            run.refused = _last_line(agent_log)
            return run
        driver = SurveyDriver(endpoint, ns, say=say, alive=lambda: agent.poll() is None)
        driver.wait_ready()
        recorder = _start(["record", "--out", str(mission), "--connect", endpoint, "--ns", ns, "--site", "cell"],
                          rec_log)
        if not _wait_line(recorder, rec_log, "-> ", 60.0):
            run.failed = f"the recorder did not start: {_last_line(rec_log)}"
            return run
        say(f"  [{source}] agent and recorder up ({time.monotonic() - t_start:.1f} s); transit port")
        t0 = driver.robot_now
        t_survey = time.monotonic()
        try:
            run.transit = driver.transit()
            if not run.transit.startswith("done"):
                raise SurveyError(f"the transit failed: {run.transit}")
            for k, stop in enumerate(stops, 1):
                say(f"  [{source}] stop {k}/{len(stops)}: goal ({stop.x}, {stop.y}, {stop.yaw_deg:g} deg)")
                where = driver.goto(stop)
                took = driver.sweep(*sweep)
                run.stops.append(where)
                say(f"    {where}; sweep {took:.1f} s robot time")
            run.ok = True
        except SurveyError as exc:
            run.failed = str(exc)
            say(f"  [{source}] FAILED: {exc}")
        run.robot_s = driver.robot_now - t0
        run.wall_s["survey"] = time.monotonic() - t_survey
        code = _stop(recorder)
        if code != 0:
            say(f"  [{source}] the recorder exited {code}: {_last_line(rec_log)}")
        try:
            run.end_pose = driver.truth_by_switching()
        except SurveyError as exc:
            say(f"  [{source}] no truth at the end: {exc}")
        run.estimate, run.truth = driver.estimate_track(), driver.truth_track()
    finally:
        if driver is not None:
            driver.close()
        if recorder is not None:
            _stop(recorder)
        _stop(agent)
    if mission.exists() and run.stops:
        say(f"  [{source}] mirrax export {mission.name} --cloud {cloud.name}")
        t_export = time.monotonic()
        done = subprocess.run([sys.executable, "-m", "mirrax.cli", "export", str(mission), "--cloud", str(cloud)],
                              cwd=ROOT, capture_output=True, text=True, timeout=900)
        run.wall_s["export"] = time.monotonic() - t_export
        if done.returncode == 0 and cloud.exists():
            run.cloud = cloud
        else:
            err = [ln for ln in done.stderr.replace("\r", "\n").splitlines() if ln.strip()]
            run.failed = run.failed or f"export exited {done.returncode}: {err[-1].strip() if err else ''}"
    run.wall_s["total"] = time.monotonic() - t_start
    return run
