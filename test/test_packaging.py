"""Every third-party module the two packages import is declared where a ROS 2 user's tools
look (issue 17, item 10): in ``package.xml`` as a rosdep key (for ``rosdep install``; the
keys the public rosdistro lacks are defined in ``rosdep/lyapet.yaml``) and in ``setup.py``
as ``install_requires``. A colcon workspace built by a Python without them fails at
``ros2 run`` with a ModuleNotFoundError; the declarations are what prevents that."""
import ast
import re
import sys
from xml.etree import ElementTree

import pytest
import yaml

from conftest import ROOT

pytestmark = [pytest.mark.ros]

#: module -> (pip distribution, rosdep key)
THIRD_PARTY = {"numpy": ("numpy", "python3-numpy"), "scipy": ("scipy", "python3-scipy"),
               "yaml": ("PyYAML", "python3-yaml"),
               "matplotlib": ("matplotlib", "python3-matplotlib"),
               "threadpoolctl": ("threadpoolctl", "python3-threadpoolctl"),
               "mcap": ("mcap", "python3-mcap-pip")}
#: ROS packages: their rosdep key is their name
ROS = {"rclpy", "sensor_msgs", "diagnostic_msgs", "rosgraph_msgs", "builtin_interfaces",
       "rcl_interfaces", "launch", "launch_ros", "ament_index_python"}
#: keys the public rosdistro defines (rosdep/python.yaml there)
ROSDISTRO = {"python3-numpy", "python3-scipy", "python3-yaml", "python3-matplotlib",
             "python3-pytest"}
PACKAGES = ("lyapet_plant_sim", "lyapet_ros")


def imported(pkg: str) -> set[str]:
    """Top-level modules imported anywhere in the package (functions included), launch
    files too; the project's own and the standard library's left out."""
    out = set()
    for f in (ROOT / "src" / pkg).rglob("*.py"):
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.Import):
                out |= {a.name.split(".")[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                out.add(node.module.split(".")[0])
    return out - set(sys.stdlib_module_names) - set(PACKAGES) - {"__future__", "setuptools"}


def exec_depends(pkg: str) -> set[str]:
    tree = ElementTree.parse(ROOT / "src" / pkg / "package.xml")
    return {e.text for e in tree.getroot() if e.tag in ("exec_depend", "depend")}


def install_requires(pkg: str) -> set[str]:
    text = (ROOT / "src" / pkg / "setup.py").read_text()
    block = re.search(r"install_requires=\[(.*?)\]", text, re.S).group(1)
    return set(re.findall(r'"([^"]+)"', block))


@pytest.mark.parametrize("pkg", PACKAGES)
def test_every_imported_package_is_declared_for_rosdep_and_pip(pkg):
    mods = imported(pkg)
    assert mods <= set(THIRD_PARTY) | ROS, f"classify {mods - set(THIRD_PARTY) - ROS}"
    deps = exec_depends(pkg)
    for m in mods & set(THIRD_PARTY):
        dist, key = THIRD_PARTY[m]
        assert key in deps, f"{pkg}/package.xml lacks <exec_depend>{key}</exec_depend>"
        assert dist in install_requires(pkg), f"{pkg}/setup.py lacks {dist}"
    for m in mods & ROS:
        assert m in deps, f"{pkg}/package.xml lacks <exec_depend>{m}</exec_depend>"
    assert "threadpoolctl" in mods if pkg == "lyapet_plant_sim" else "mcap" in mods


def test_every_rosdep_key_resolves_in_rosdistro_or_in_the_shipped_source():
    ours = yaml.safe_load((ROOT / "rosdep" / "lyapet.yaml").read_text())
    pins = {line.split("==")[0].lower() for line in (ROOT / "requirements.txt").read_text(
        ).splitlines() if "==" in line}
    for pkg in PACKAGES:
        for key in exec_depends(pkg):
            if key.startswith("python3-"):
                assert key in ROSDISTRO or key in ours, key
    for key, rule in ours.items():
        for distro in ("debian", "ubuntu"):                  # apt package or pip name
            pip = rule[distro].get("pip", {}).get("packages", []) if isinstance(
                rule[distro], dict) else []
            assert all(p.lower() in pins for p in pip), (key, pip)   # pinned for CI too
