"""ament_python package lyapet_plant_sim."""
import sys
from glob import glob

from setuptools import find_packages, setup

package_name = "lyapet_plant_sim"
# the scenario files live in the repository's config/, beside src/: a workspace made of
# src/ alone would install none, and every node and `lyapet run NAME` would miss them
# (colcon's package discovery reads this file with --dry-run: it fails in the build)
configs = sorted(glob("../../config/*.yaml"))
if not configs and "--dry-run" not in sys.argv:
    sys.exit(f"{package_name}: no scenario files in ../../config/*.yaml: put the whole "
             "lyapet repository into the workspace (ws/src/lyapet/{src,config}), not its "
             "src/ directory alone")

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", configs),
    ],
    # what the code imports (rosdep keys in package.xml; the pins in requirements.txt)
    install_requires=["setuptools", "numpy", "scipy", "PyYAML", "threadpoolctl"],
    zip_safe=True,
    maintainer="lyapet maintainers",
    maintainer_email="maintainers@lyapet.dev",
    description="Plant models and the plant_sim ROS 2 node of lyapet.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            # signals held while it loads (lyapet_plant_sim/node/console.py)
            "plant_sim = lyapet_plant_sim.node.console:plant_sim",
        ],
    },
)
