"""Only what pyproject.toml cannot say: the found packages plus ``assets/``, installed as the
package ``mirrax_assets`` so that importlib.resources finds the description outside the checkout.
Each folder under assets/ is listed as a package of data files, which is how setuptools wants
package data (a new world folder is picked up without editing this file)."""

from pathlib import Path

from setuptools import find_packages, setup

ASSETS = Path(__file__).resolve().parent / "assets"
asset_packages = ["mirrax_assets"] + [
    "mirrax_assets." + ".".join(d.relative_to(ASSETS).parts)
    for d in sorted(ASSETS.rglob("*"))
    if d.is_dir() and "__pycache__" not in d.parts
]

setup(
    packages=[*find_packages(include=["robot_agent*", "groundstation*", "mirrax*"]), *asset_packages],
    package_dir={"mirrax_assets": "assets"},
    package_data={
        **{name: ["*"] for name in asset_packages},
        "robot_agent.servos.dynamixel": ["*.toml"],  # the control tables
        "groundstation": ["input_page/*"],  # the pilot's input page
    },
)
