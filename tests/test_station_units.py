"""The ground station's pure parts: pilot lock, cmd_vel streaming, floor picking, overlays, presets."""

from __future__ import annotations

import math

import numpy as np
import pytest

from groundstation.drive import ZERO, DriveStreamer
from groundstation.overlays import loop_segments, outline_segments, ray_floor, support_segments
from groundstation.pilot import PilotLock
from groundstation.presets import LEG_PRESETS, needs_port_transit
from robot_agent.model import geometry


class FakeClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def test_one_pilot_at_a_time_and_listeners_hear_changes():
    lock = PilotLock()
    changes = []
    lock.on_change(lambda old, new: changes.append((old, new)))
    assert lock.take(1)
    assert not lock.take(2), "a second browser must not take control from the pilot"
    assert lock.is_pilot(1) and not lock.is_pilot(2) and not lock.is_pilot(None)
    assert not lock.release(2)
    assert lock.release(1)
    assert lock.take(2)
    assert changes == [(None, 1), (1, None), (None, 2)]


def test_streamer_sends_while_a_source_is_active_then_one_zero_then_nothing():
    sent = []
    clock = FakeClock()
    s = DriveStreamer(sent.append, hold_timeout_s=0.25, clock=clock)
    assert s.tick() is None and sent == []
    s.set_latched((0.1, 0.0, 0.0))
    assert s.tick() == (0.1, 0.0, 0.0)
    s.hold((0.0, 0.2, 0.0))
    assert s.tick() == (0.0, 0.2, 0.0), "a held button wins over the latched twist"
    clock.t = 0.3  # the hold stopped reporting: back to the latched twist
    assert s.tick() == (0.1, 0.0, 0.0)
    s.set_latched(None)
    assert s.tick() == ZERO, "stopping sends one zero twist"
    assert s.tick() is None, "then the stream goes quiet"
    assert sent == [(0.1, 0.0, 0.0), (0.0, 0.2, 0.0), (0.1, 0.0, 0.0), ZERO]


def test_jog_is_a_burst_and_stop_clears_everything_at_once():
    sent = []
    clock = FakeClock()
    s = DriveStreamer(sent.append, clock=clock)
    s.jog((0.1, 0.0, 0.0), 0.5)
    assert s.tick() == (0.1, 0.0, 0.0)
    clock.t = 0.6
    assert s.tick() == ZERO
    s.set_latched((0.2, 0.0, 0.0))
    s.hold((0.3, 0.0, 0.0))
    s.stop()
    assert sent[-1] == ZERO and s.active is None and s.tick() is None


def test_ray_floor_picks_the_floor_point_and_refuses_rays_that_miss_it():
    p = ray_floor((1.0, 2.0, 2.0), (0.0, 0.0, -1.0))
    assert np.allclose(p, (1.0, 2.0, 0.0))
    d = np.array([1.0, 0.0, -1.0]) / math.sqrt(2)
    assert np.allclose(ray_floor((0.0, 0.0, 1.0), d), (1.0, 0.0, 0.0))
    assert ray_floor((0.0, 0.0, 1.0), (1.0, 0.0, 0.0)) is None  # parallel to the floor
    assert ray_floor((0.0, 0.0, 1.0), (0.0, 0.0, 1.0)) is None  # looking up
    assert ray_floor((0.0, 0.0, -1.0), (0.0, 0.0, -1.0)) is None  # below the floor, looking down


def test_overlays_close_every_outline_rectangle_and_the_support_polygon(desc):
    sq = loop_segments(np.array([[0, 0], [1, 0], [1, 1], [0, 1]]), 0.5)
    assert sq.shape == (4, 2, 3) and np.allclose(sq[-1, 1], (0, 0, 0.5))
    seg = outline_segments(desc, 0.0, 0.0, 0.0)
    assert seg.shape == (4 * len(geometry.outline(desc, 0.0, 0.0)), 2, 3)
    sup, com, margin = support_segments(desc, 0.0, 0.0, 0.0)
    assert sup.shape == (4, 2, 3)
    assert margin == pytest.approx(geometry.balance(desc, 0.0, 0.0).support_margin)
    assert com.shape == (2,)


def test_presets_are_within_the_joint_limits_and_only_the_straight_line_needs_port_transit(desc):
    labels = [p.label for p in LEG_PRESETS]
    assert labels[0] == "U" and "Straight" in labels
    for p in LEG_PRESETS:
        phi1, phi2 = math.radians(p.phi1_deg), math.radians(p.phi2_deg)
        assert desc.limits.legs[0].contains(phi1) and desc.limits.legs[1].contains(phi2), p
        assert needs_port_transit(desc, phi1, phi2) == (p.label == "Straight"), p


def test_the_leg_preview_says_how_the_target_balances(desc):
    from groundstation.panel import balance_line
    from robot_agent.model.report import model_report

    def line(phi1_deg, phi2_deg):
        return balance_line(model_report(desc, math.radians(phi1_deg), math.radians(phi2_deg)))

    assert line(0, 0) == "counter-mass to balance: **3.0 kg** per leg"  # SPEC section 4: about 3.0 kg
    assert line(70, -110) == "balanced: the CoM is 4 mm from the geometric centre"  # the Z
    assert line(90, -90) == "equal counter-masses cannot balance it here"  # the wheels in one line
