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
    "A", "gsi", "gsi_min", "det_min", "det_max", "footprint_width_m", "com_xy_m",
    "geometric_centre_xy_m", "support_margin_m", "counter_mass_per_leg_kg",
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
    heavy = json.loads(run("model", "--legs", "0,0", "--payload-kg", "2", "--json").stdout)
    assert heavy["counter_mass_per_leg_kg"] > data["counter_mass_per_leg_kg"]
    line = json.loads(run("model", "--legs", "90,-90", "--json").stdout)
    assert line["footprint_width_m"] == pytest.approx(0.123)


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
    assert out.returncode != 0 and "payload" in out.stderr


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
