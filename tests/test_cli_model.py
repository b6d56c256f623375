"""The CLI contract of ``mirrax model`` and ``mirrax analyze controllability``, run as a user would."""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from robot_agent.model.kinematics import actuation_matrix

MIRRAX = str(Path(sys.executable).with_name("mirrax"))
KEYS = {
    "A", "gsi", "gsi_min", "det_min", "det_max", "footprint_width_m", "com_xy_m", "com_z_m",
    "geometric_centre_xy_m", "support_margin_m", "counter_mass_per_leg_kg", "counter_mass_status",
    "counter_mass_residual_m", "counter_mass_reason", "lift_deg", "payload_kg",
}


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([MIRRAX, *args], capture_output=True, text=True, timeout=120)


def test_model_json_contract(kp):
    out = run("model", "--legs", "30,-60", "--json")
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    assert set(data) >= KEYS
    a = np.array(data["A"])
    assert a.shape == (6, 5)
    np.testing.assert_allclose(a, actuation_matrix(kp, np.array([0, 0, 0, math.radians(30), math.radians(-60)])))
    assert data["gsi_min"] == pytest.approx(min(data["gsi"].values()))
    assert set(data["gsi"]) == {"123", "124", "134", "234", "1234"}
    assert data["det_min"] <= data["det_max"]


def test_model_reference_values():
    data = json.loads(run("model", "--legs", "0,0", "--json").stdout)
    assert data["gsi"]["1234"] == pytest.approx(0.2357, abs=5e-5)
    assert data["footprint_width_m"] == pytest.approx(0.4865)
    assert data["counter_mass_per_leg_kg"] == pytest.approx(3.0, abs=0.05)
    assert data["counter_mass_status"] == "needs_mass"
    line = json.loads(run("model", "--legs", "90,-90", "--json").stdout)
    assert line["footprint_width_m"] == pytest.approx(0.123)


def test_model_counter_mass_answers_and_lift():
    # SPEC 4 / paper Mass Balance: the U needs about 3.0 kg per leg; the Z shape balances itself;
    # at the straight line equal masses on the leg ends cannot balance it (null, not 0)
    z = json.loads(run("model", "--legs", "70,-110", "--json").stdout)
    assert z["counter_mass_status"] == "balanced" and z["counter_mass_per_leg_kg"] == 0.0
    assert z["counter_mass_residual_m"] < 0.005
    line = json.loads(run("model", "--legs", "90,-90", "--json").stdout)
    assert line["counter_mass_status"] == "cannot_balance" and line["counter_mass_per_leg_kg"] is None
    assert "one line" in line["counter_mass_reason"]
    # 2 kg on the raised lever (tip over the pivot): 4.50 kg per leg, more than unloaded (paper: 4.24 against 2.72)
    heavy = json.loads(run("model", "--legs", "0,0", "--lift-deg", "90", "--payload-kg", "2", "--json").stdout)
    assert heavy["lift_deg"] == 90.0 and heavy["payload_kg"] == 2.0
    assert heavy["counter_mass_status"] == "needs_mass"
    assert heavy["counter_mass_per_leg_kg"] == pytest.approx(4.50, abs=0.01)
    # raised, 2.55 kg of the robot's 11.8 sits higher: the arm's 0.55 kg at 0.91 of 0.2 m plus
    # its 0.02 m, the payload at 0.2 m, both above the 0.02 m pivot
    assert heavy["com_z_m"] == pytest.approx((0.55 * (0.02 + 0.182 + 0.02) + 2.0 * (0.02 + 0.2)) / 11.8, abs=1e-9)
    text = run("model", "--legs", "90,-90", "--lift-deg", "30")
    assert text.returncode == 0, text.stderr
    assert "arm lift 30.0 deg" in text.stdout
    assert "counter-mass per leg none (cannot_balance): the wheels are in one line" in text.stdout
    u = run("model", "--legs", "0,0").stdout
    assert "counter-mass per leg 3.011 kg (needs_mass)" in u


@pytest.mark.parametrize(
    ("legs", "needle"),
    [("200,0", "leg 1 at 200.0 deg"), ("0,10", "leg 2 at 10.0 deg"), ("0", "two angles"), ("a,b", "numbers")],
)
def test_model_refuses_bad_legs(legs, needle):
    out = run("model", "--legs", legs, "--json")
    assert out.returncode != 0
    assert out.stdout == ""
    assert needle in out.stderr and len(out.stderr.strip().splitlines()) == 1


def test_model_refuses_overweight_payload():
    out = run("model", "--legs", "0,0", "--payload-kg", "5")
    assert out.returncode == 2 and "payload 5 kg is outside [0, 2] kg" in out.stderr


@pytest.mark.parametrize(("lift", "needle"), [("95", "arm lift 95.0 deg is outside its limit [0.0, 90.0] deg"),
                                              ("-1", "arm lift -1.0 deg"), ("nan", "arm lift is not a finite number")])
def test_model_refuses_bad_lift(lift, needle):
    out = run("model", "--legs", "0,0", f"--lift-deg={lift}", "--json")
    assert out.returncode == 2 and out.stdout == ""
    assert needle in out.stderr and len(out.stderr.strip().splitlines()) == 1


def test_analyze_controllability_writes_maps(tmp_path: Path):
    out = run("analyze", "controllability", "--out", str(tmp_path / "maps"))
    assert out.returncode == 0, out.stderr
    pngs = sorted((tmp_path / "maps").glob("*.png"))
    assert len(pngs) == 5
    for p in pngs:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 10_000
    with (tmp_path / "maps" / "controllability.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 38 * 38  # 5 deg steps over [-5.7, 183.3] and [-183.3, 5.7] deg
    u = next(r for r in rows if float(r["phi1_deg"]) == 0 and float(r["phi2_deg"]) == 0)
    assert float(u["gsi_1234"]) == pytest.approx(0.2357, abs=1e-4)
    z = next(r for r in rows if float(r["phi1_deg"]) == 45 and float(r["phi2_deg"]) == -45)
    assert float(z["det_min"]) == pytest.approx(0.0, abs=1e-6)
    assert "row 38/38" in out.stderr  # progress was shown
