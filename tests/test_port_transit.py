"""The port-transit assistant's state machine (robot_agent.control.port_transit), pure: against a
kinematic stand-in for the robot and synthetic scans of a wall with a port (tests/port_scenes.py).
The same machine inside the agent, against the simulator, is tests/test_port_transit_e2e.py."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pytest
from port_scenes import PortScene, chord_at_lidar, scene_scan

from robot_agent.control.port_transit import (
    FIND_SCANS,
    LOST_S,
    STEP_TIMEOUT_S,
    AxisFusion,
    Command,
    Inputs,
    PortTransit,
    Step,
    TransitConfig,
    axis_twist,
    in_sweep,
)
from robot_agent.model.port_finder import PortAxis, find_port, observe_tunnel

DEG = math.pi / 180
DT = 0.01
SCAN_EVERY = 10  # ticks: the front LiDAR's 10 Hz


@pytest.fixture(scope="module")
def cfg(desc):
    return TransitConfig.from_description(desc)


@dataclass
class Plant:
    """The robot as the assistant sees it, kinematic: a twist moves it exactly; the legs move at
    the leg rate once asked; the supervisor's mode as the agent reports it (idle after the dwell
    with a zero twist). It holds the assistant to the rules: legs asked for only while idle."""

    desc: object
    x: np.ndarray
    scene: PortScene
    legs_stuck: bool = False
    arm_stuck: bool = False
    arm: float = 0.0
    still_for: float = 0.0
    targets: tuple[float, float] | None = None
    arm_target: float | None = None
    port_transit: bool = False
    steps: list[str] = field(default_factory=list)

    @property
    def mode(self) -> str:
        if self.targets is not None or self.arm_target is not None:
            return "reconfiguring"
        return "idle" if self.still_for >= self.desc.control.stationary_dwell_s else "settling"

    def apply(self, cmd: Command) -> None:
        if cmd.port_transit is not None:
            self.port_transit = cmd.port_transit
        if cmd.legs is not None or cmd.arm_lift is not None:
            assert self.mode == "idle", "legs asked for while the base is not still"
            assert cmd.twist == (0.0, 0.0, 0.0)
        if cmd.legs is not None:
            self.targets = cmd.legs
        if cmd.arm_lift is not None:
            self.arm_target = cmd.arm_lift
        if self.targets is not None or self.arm_target is not None:
            assert cmd.twist == (0.0, 0.0, 0.0), "drove while reconfiguring"
        vx, vy, wz = cmd.twist
        c, s = math.cos(self.x[2]), math.sin(self.x[2])
        self.x[:3] += DT * np.array([c * vx - s * vy, s * vx + c * vy, wz])
        self.still_for = self.still_for + DT if cmd.twist == (0.0, 0.0, 0.0) else 0.0
        rate = self.desc.limits.leg_rate * DT
        if self.targets is not None and not self.legs_stuck:
            for j in range(2):
                self.x[3 + j] += float(np.clip(self.targets[j] - self.x[3 + j], -rate, rate))
            if np.allclose(self.x[3:], self.targets, atol=1e-6):
                self.targets = None
        if self.arm_target is not None and not self.arm_stuck:
            self.arm += float(np.clip(self.arm_target - self.arm, -rate, rate))
            self.arm_target = None if abs(self.arm - self.arm_target) < 1e-6 else self.arm_target


def run(cfg, plant: Plant, seconds: float, machine: PortTransit | None = None, noise: int | None = None,
        on_tick=None) -> PortTransit:
    machine = machine or PortTransit(cfg, 0.0)
    rng = np.random.default_rng(noise) if noise is not None else None
    t = machine._t
    for k in range(round(seconds / DT)):
        t += DT
        if k % SCAN_EVERY == 0:
            scan = scene_scan(plant.desc, plant.scene, plant.x, rng)
            finding = find_port(scan, cfg.port) if machine.wants_port() else None
            axis = machine.fusion.axis
            tunnel = observe_tunnel(scan, axis, cfg.port) if axis is not None and machine.wants_tunnel() else None
            machine.on_scan(t, scan, finding, tunnel)
        cmd = machine.tick(Inputs(t, plant.x.copy(), plant.mode, plant.arm))
        plant.apply(cmd)
        if not plant.steps or plant.steps[-1] != machine.step.value:
            plant.steps.append(machine.step.value)
        if on_tick is not None:
            on_tick(machine, plant)
        if not machine.active:
            break
    return machine


def new_plant(desc, x=(-1.75, 0.0, 0.0, 0.0, 0.0), scene: PortScene | None = None, **kw) -> Plant:
    return Plant(desc, np.array(x, dtype=float), scene or PortScene(chord=chord_at_lidar(desc)), **kw)


# ----------------------------------------------------------------------------------------- pieces


def test_axis_twist_steers_onto_the_axis(cfg):
    axis = PortAxis(np.zeros(2), np.array([1.0, 0.0]))
    # behind the face, to the axis' left, turned left: forward, to the right, turning right
    (vx, vy, wz), e_a, e_l, e_th = axis_twist(np.array([-1.0, 0.01, 0.1, 0, 0]), axis, -0.5, cfg.kp, 0.2)
    assert (e_a, e_l, e_th) == pytest.approx((0.5, -0.01, -0.1))
    assert vx == pytest.approx(0.2 * math.cos(0.1) - 0.02 * math.sin(0.1), abs=1e-9) and wz < 0
    assert vy < 0  # to the right in the body frame
    stopped, *_ = axis_twist(np.array([-1.0, 0.0, 0.0, 0, 0]), axis, -0.5, cfg.kp, 0.2, gate=0.0)
    assert stopped == pytest.approx((0.0, 0.0, 0.0))
    back, *_ = axis_twist(np.array([0.0, 0.0, 0.0, 0, 0]), axis, -0.5, cfg.kp, 0.2, forward_only=True)
    assert back == pytest.approx((0.0, 0.0, 0.0))


def test_a_legs_sweep_sector(cfg):
    joint = np.zeros(2)
    # a leg turning from pointing +y (90 deg) to pointing +x (0 deg): the quadrant between
    pts = np.array([[0.3, 0.3], [0.3, -0.3], [-0.3, 0.3], [2.0, 2.0], [0.0, 0.3]])
    hit = in_sweep(pts, joint, math.pi / 2, 0.0, 0.45, 0.06)
    assert hit.tolist() == [True, False, False, False, False]  # not where the leg is now


def test_fusion_weights_and_gates(cfg):
    f = AxisFusion()
    axis = PortAxis(np.zeros(2), np.array([1.0, 0.0]))
    assert f.add(0.0, axis.shifted(0.004), 0.004)
    assert f.add(0.1, axis, 0.0002)  # a head-on finding outweighs an oblique one
    assert abs(float(f.axis.frame(np.zeros(2))[1])) < 1e-4
    assert not f.add(0.2, axis.shifted(0.05), 0.001)  # 5 cm off: not the port
    assert f.rejected_since == 0.2
    assert f.add(0.3, axis, 0.001) and f.rejected_since is None


# ----------------------------------------------------------------------------------------- the run


def test_the_whole_transit_in_order(cfg, desc):
    plant = new_plant(desc, x=(-1.6, 0.15, 6 * DEG, 0.0, 0.0), arm=0.4)
    worst = []

    def watch(machine, p):
        if machine.step == Step.PASS and p.x[0] > -0.7:
            worst.append(abs(p.x[1]) + cfg.wheel_reach * abs(p.x[2]))

    m = run(cfg, plant, 120.0, noise=5, on_tick=watch)
    assert m.ended == "done", m.status()
    assert plant.steps == ["find", "align", "fold", "approach", "straighten", "pass", "open", "done"]
    assert m.status() == f"done: in {m.elapsed:.1f} s"
    np.testing.assert_allclose(plant.x[3:], cfg.legs_u, atol=1e-6)
    assert plant.arm == pytest.approx(cfg.arm_lowered)  # lowered at the fold
    assert not plant.port_transit  # on for the straight line, off at the end
    # through the port every wheel on the axis within a millimetre and a half, and out beyond
    assert worst and max(worst) < 0.0015
    assert plant.x[0] - cfg.l1 - cfg.sweep_radius[0] > plant.scene.thickness
    assert m.far == pytest.approx(plant.scene.thickness, abs=0.04)


def test_port_not_found(cfg, desc):
    plant = new_plant(desc, scene=PortScene(chord=chord_at_lidar(desc), has_port=False))
    m = run(cfg, plant, STEP_TIMEOUT_S[Step.FIND] + 1.0)
    assert m.ended == "failed" and m.status() == "failed: find: port not found: no gap in the wall in front"
    assert plant.x[0] == -1.75  # it never moved


def test_lost_while_aligning(cfg, desc):
    plant = new_plant(desc)
    m = run(cfg, plant, 1.5)
    assert m.step == Step.ALIGN and len(m.fusion.findings) >= FIND_SCANS
    plant.scene = PortScene(chord=chord_at_lidar(desc), has_port=False)  # the port is no longer seen
    m = run(cfg, plant, LOST_S + 1.0, machine=m)
    assert m.ended == "failed" and m.status().startswith("failed: align: port lost: not seen for")


def test_something_in_the_folds_sweep_blocks_it(cfg, desc):
    class Post(PortScene):  # a post in front of the robot's left, where the front leg folds
        def segments(self):
            post = np.array([[[-0.34, 0.17], [-0.34, 0.23]]])
            return np.concatenate([super().segments(), post])

    plant = new_plant(desc, scene=Post(chord=chord_at_lidar(desc)))
    m = run(cfg, plant, 30.0)
    assert m.ended == "failed" and m.status().startswith("failed: fold: blocked: something at (-0.3")
    assert "in leg 2's sweep" in m.status()


@pytest.mark.parametrize(
    ("action", "text"),
    [
        (lambda m: m.cancel("cmd_mode cancel"), "cancelled: align: cmd_mode cancel"),
        (lambda m: m.cancel("e-stop", "stopped"), "stopped: align: e-stop"),
        (lambda m: m.refused("cmd_vel", "refused: e-stop latched; reset to release"),
         "failed: align: cmd_vel refused: e-stop latched; reset to release"),
    ],
    ids=["cancel", "stop", "refused"],
)
def test_ending_it_from_outside(cfg, desc, action, text):
    plant = new_plant(desc)
    m = run(cfg, plant, 2.0)
    assert m.step == Step.ALIGN and m.active
    action(m)
    assert not m.active and m.status() == text
    assert m.tick(Inputs(m._t + DT, plant.x, plant.mode, 0.0)) == Command()  # nothing more: the base still


def test_contact_ends_it(cfg, desc):
    plant = new_plant(desc)
    m = run(cfg, plant, 2.0)
    cmd = m.tick(Inputs(m._t + DT, plant.x, plant.mode, 0.0, ("port_wall",)))
    assert cmd == Command() and m.status() == "failed: align: blocked: in contact with port_wall"


def test_a_fold_that_never_arrives_times_out(cfg, desc):
    plant = new_plant(desc, legs_stuck=True)
    m = run(cfg, plant, 120.0)
    assert m.ended == "failed"
    limit = STEP_TIMEOUT_S[Step.FOLD]
    assert m.status() == f"failed: fold: timed out after {limit:.0f} s (legs to (0, -90) deg, at (0, 0))"


def test_it_does_not_go_in_with_the_arm_up(cfg, desc):
    plant = new_plant(desc, arm=0.4, arm_stuck=True)  # the lift does not come down
    m = run(cfg, plant, 120.0)
    limit = STEP_TIMEOUT_S[Step.FOLD]
    assert m.status() == f"failed: fold: timed out after {limit:.0f} s (lowering the arm, at 23 deg)"
    assert plant.x[0] < -0.7  # never nearer the wall than the fold's place
    # and should the arm rise once it is on its way in, it stops there
    plant = new_plant(desc)
    def raise_in_the_pass(machine, p):
        if machine.step == Step.PASS:
            p.arm = 0.3

    m = run(cfg, plant, 120.0, on_tick=raise_in_the_pass)
    assert m.status() == "failed: pass: the arm is up (17.2 deg): the sensor head would strike the port"
