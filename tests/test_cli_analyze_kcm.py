"""The CLI contract of ``mirrax analyze kcm``, run as a user would (a real process)."""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

MIRRAX = str(Path(sys.executable).with_name("mirrax"))


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([MIRRAX, "analyze", "kcm", *args], capture_output=True, text=True, timeout=300)


def test_json_at_the_u():
    out = run("--legs", "0,0", "--json")
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)  # exactly one object
    assert data["kcm_rank"] == 10 and isinstance(data["kcm_rank"], int)
    assert data["state_dim"] == 10
    assert data["legs_deg"] == [0.0, 0.0]
    assert data["kcm_rank_by_set"] == {"123": 10, "124": 10, "134": 10, "234": 10, "1234": 10}
    for r in data["wheel_sets"].values():
        assert r["rank_Bx"] == 5
        assert len(r["singular_values"]) == 10 and r["singular_values"][0] == 1.0
        assert r["sigma_min"] == min(r["singular_values"]) > r["tolerance"] > 0
    # Borisov |det| alongside; at the U every triplet is well away from zero (SPEC: min > 0.4)
    assert set(data["det"]) == {"123", "124", "134", "234"}
    assert data["det_min"] == pytest.approx(min(data["det"].values())) and data["det_min"] > 0.4
    assert data["friction"] == {"wheel": 0.01, "leg": 0.1, "roller": 1e-05}


def test_json_at_45_45_shows_the_triplet_drop():
    data = json.loads(run("--legs", "45,-45", "--json").stdout)
    assert data["kcm_rank"] == 10
    ranks = data["kcm_rank_by_set"]
    assert ranks["123"] == ranks["234"] == 9 and ranks["124"] == ranks["134"] == 10
    assert data["det"]["123"] == pytest.approx(0.0, abs=1e-12)
    assert data["det"]["234"] == pytest.approx(0.0, abs=1e-12)
    assert data["wheel_sets"]["123"]["rank_Bx"] == 4
    assert data["wheel_sets"]["123"]["sigma_min"] < 1e-14
    off = json.loads(run("--legs", "45,-45", "--json", "--no-friction").stdout)
    assert off["kcm_rank"] == 10 and off["kcm_rank_by_set"]["123"] == 8  # 2 rank(B_x) without friction
    assert off["friction"] == {"wheel": 0.0, "leg": 0.0, "roller": 0.0}


def test_text_report():
    out = run("--legs", "135,-135")
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert "state dim 10" in lines[0]
    assert any(ln.split()[:4] == ["wheels", "124", "rank", "9"] for ln in lines)
    assert any(ln.split()[:4] == ["wheels", "1234", "rank", "10"] for ln in lines)


def test_map_writes_csv_and_figures(tmp_path: Path):
    out_dir = tmp_path / "kcm"
    out = run("--out", str(out_dir))
    assert out.returncode == 0, out.stderr
    written = [Path(p) for p in out.stdout.split()]
    assert {p.name for p in written} == {
        "kcm.csv", "kcm.png", "kcm_rank_123.png", "kcm_rank_124.png", "kcm_rank_134.png",
        "kcm_rank_234.png", "kcm_rank_1234.png", "kcm_sigma_min.png",
    }
    for p in written:
        assert p.parent == out_dir and p.exists()
        if p.suffix == ".png":
            assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 10_000
    with (out_dir / "kcm.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 38 * 38  # 5 deg steps over [-5.7, 183.3] and [-183.3, 5.7] deg
    assert all(int(r["rank_1234"]) == 10 for r in rows)
    drops = {(float(r["phi1_deg"]), float(r["phi2_deg"])): r for r in rows if int(r["rank_min_triplets"]) < 10}
    assert set(drops) == {(45.0, -45.0), (135.0, -135.0)}
    z = drops[(45.0, -45.0)]
    assert int(z["rank_123"]) == int(z["rank_234"]) == 9 and int(z["rank_124"]) == 10
    assert float(z["det_123"]) == pytest.approx(0.0, abs=1e-12) and int(z["rank_Bx_123"]) == 4
    # everywhere else every triplet's |det| is clear of zero and its rank full
    others = [r for r in rows if (float(r["phi1_deg"]), float(r["phi2_deg"])) not in drops]
    assert min(float(r[f"det_{s}"]) for r in others for s in ("123", "124", "134", "234")) > 1e-7
    assert "row 38/38" in out.stderr  # progress was shown


def test_map_with_a_coarser_step(tmp_path: Path):
    out = run("--out", str(tmp_path), "--step-deg", "45")
    assert out.returncode == 0, out.stderr
    with (tmp_path / "kcm.csv").open() as f:
        rows = list(csv.DictReader(f))
    # multiples of 45 deg within the limits: 0, 45, 90, 135, 180 and -180, ..., 0
    assert len(rows) == 25
    r = next(r for r in rows if float(r["phi1_deg"]) == 45 and float(r["phi2_deg"]) == -45)
    assert int(r["rank_123"]) == 9
    assert "row 5/5" in out.stderr


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--legs", "200,0", "--json"], "leg 1 at 200.0 deg"),
        (["--legs", "0,10", "--json"], "leg 2 at 10.0 deg"),
        (["--legs", "0", "--json"], "two angles"),
        (["--legs", "a,b", "--json"], "numbers"),
        (["--legs", "nan,0", "--json"], "not a finite number"),
        (["--out", "OUT", "--step-deg", "0"], "--step-deg must be positive"),
        (["--out", "OUT", "--step-deg", "-5"], "--step-deg must be positive"),
        ([], "exactly one of --legs"),
        (["--legs", "0,0", "--out", "OUT"], "exactly one of --legs"),
    ],
)
def test_bad_input_is_one_line_exit_2(tmp_path: Path, args, needle):
    args = [str(tmp_path / "out") if a == "OUT" else a for a in args]
    out = run(*args)
    assert out.returncode == 2
    assert out.stdout == ""
    assert needle in out.stderr and len(out.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()


def test_the_closed_form_names_the_paper_configurations():
    """At the straight line and the inverted U the four-wheel rank is still 10 (the paper: every
    configuration), though the triplets' margins shrink towards |phi| -> 180 deg."""
    for legs in ("90,-90", "180,-180", "-5,5"):
        data = json.loads(run(f"--legs={legs}", "--json").stdout)  # = so argparse takes "-5,5" as a value
        assert data["kcm_rank"] == 10, legs
    u = json.loads(run("--legs", "0,0", "--json").stdout)
    inv = json.loads(run("--legs", "180,-180", "--json").stdout)
    assert inv["det_min"] < u["det_min"]
    assert math.isfinite(inv["wheel_sets"]["1234"]["sigma_min"])
