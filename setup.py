"""Only what pyproject.toml cannot say: the found packages plus ``assets/``, installed as the
package ``mirrax_assets`` so that importlib.resources finds the description outside the checkout."""

from setuptools import find_packages, setup

setup(
    packages=[*find_packages(include=["robot_agent*", "groundstation*", "mirrax*"]), "mirrax_assets"],
    package_dir={"mirrax_assets": "assets"},
)
