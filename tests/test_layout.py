"""The architecture as the tree states it, checked: who may import whom, what the robot side
loads, that an installed copy (not the checkout) finds its assets, and that the code passes ruff.

The rules (README, Layout):
- ``robot_agent`` imports nothing from ``groundstation`` or ``mirrax``: the robot installs alone.
- ``groundstation`` imports from ``robot_agent`` only the description, ``model``, and ``wire``.
- ``robot_agent.model`` and ``robot_agent.control`` do no I/O: no sessions, sockets, files of
  their own, serial ports or simulators.
- ``mirrax`` (the command line) is the one package that may import both sides.
"""

from __future__ import annotations

import ast
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("robot_agent", "groundstation", "mirrax")
STATION_MAY_IMPORT = ("robot_agent.description", "robot_agent.model", "robot_agent.wire")
# Modules that do I/O or simulate: never imported by the pure math.
IO_MODULES = ("zenoh", "serial", "socket", "dynamixel_sdk", "open3d", "subprocess", "threading",
              "robot_agent.wire", "robot_agent.servos", "robot_agent.sim", "robot_agent.agent")
MAX_MODULE_LINES = 600


def imports_of(path: Path) -> list[tuple[int, str]]:
    """(line, module) of every import in a file, lazy ones inside functions included."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.append((node.lineno, node.module))
    return out


def sources(package: str) -> list[Path]:
    return sorted((ROOT / package).rglob("*.py"))


def within(module: str, prefixes: tuple[str, ...]) -> bool:
    return any(module == p or module.startswith(p + ".") for p in prefixes)


def violations(package: str, forbidden) -> list[str]:
    return [f"{p.relative_to(ROOT)}:{line}: imports {mod}"
            for p in sources(package) for line, mod in imports_of(p) if forbidden(mod)]


def test_the_robot_side_imports_nothing_of_the_station():
    assert violations("robot_agent", lambda mod: within(mod, ("groundstation", "mirrax"))) == []


def test_the_station_imports_only_the_description_model_and_wire_of_the_robot():
    def forbidden(mod: str) -> bool:
        return within(mod, ("robot_agent",)) and not within(mod, STATION_MAY_IMPORT) or within(mod, ("mirrax",))

    assert violations("groundstation", forbidden) == []


@pytest.mark.parametrize("package", ["robot_agent/model", "robot_agent/control"])
def test_model_and_control_do_no_io(package):
    assert violations(package, lambda mod: within(mod, IO_MODULES)) == []


def test_no_module_is_over_the_size_limit():
    long = [f"{p.relative_to(ROOT)}: {n} lines" for pkg in PACKAGES for p in sources(pkg)
            if (n := len(p.read_text().splitlines())) > MAX_MODULE_LINES]
    assert long == []


def test_importing_the_agent_loop_loads_no_web_stack():
    code = ("import sys, robot_agent.agent.loop, mirrax.commands.agent; "
            "print(sorted(m for m in ('viser', 'mcap', 'yourdfpy', 'groundstation') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.strip() == "[]"


def test_an_installed_copy_finds_its_assets(tmp_path):
    """pip install (not editable) into a folder; from elsewhere, the description, the default world
    and the message definitions load from the installed package data, not from the checkout."""
    target = tmp_path / "site"
    build = subprocess.run(
        [sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation", "--no-index",
         "--target", str(target), str(ROOT)],
        capture_output=True, text=True, timeout=600,
    )
    assert build.returncode == 0, build.stderr[-2000:]
    assert (target / "mirrax_assets" / "worlds" / "cell" / "world.toml").is_file()
    # -I: no PYTHONPATH, no cwd on the path; the copy goes first, before the editable install's finder.
    code = (
        f"import sys; sys.path.insert(0, {str(target)!r})\n"
        "import robot_agent.description as d\n"
        "from robot_agent.sim.world import load_world\n"
        "from robot_agent.wire import messages as m\n"
        "w = load_world(None, d.load_description())\n"
        "print(d.ASSETS_DIR)\n"
        "print(len(w.solids), len(m.custom_types()))\n"
    )
    out = subprocess.run([sys.executable, "-I", "-c", code], capture_output=True, text=True, timeout=300,
                         cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-2000:]
    assets_dir, counts = out.stdout.split("\n")[:2]
    assert Path(assets_dir) == target / "mirrax_assets"
    n_solids, n_types = map(int, counts.split())
    assert n_solids > 0 and n_types == len(list((ROOT / "assets" / "msg").glob("*.msg")))
    shutil.rmtree(target)


def test_the_code_passes_ruff():
    ruff = shutil.which("ruff", path=str(Path(sys.executable).parent))
    assert ruff is not None, "ruff is a test dependency (pyproject [test])"
    out = subprocess.run([ruff, "check", "--no-cache", "."], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert out.returncode == 0, out.stdout[-4000:]
