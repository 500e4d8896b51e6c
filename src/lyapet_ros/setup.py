"""ament_python package lyapet_ros."""
import sys
from glob import glob

from setuptools import find_packages, setup

package_name = "lyapet_ros"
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
        ("share/" + package_name + "/config", configs + sorted(glob("../../config/*.xml"))),
        ("share/" + package_name + "/launch", sorted(glob("launch/*.launch.py"))),
    ],
    # what the code imports (rosdep keys in package.xml; the pins in requirements.txt)
    install_requires=["setuptools", "numpy", "scipy", "PyYAML", "threadpoolctl",
                      "matplotlib", "mcap"],
    zip_safe=True,
    maintainer="lyapet maintainers",
    maintainer_email="maintainers@lyapet.dev",
    description="Event-triggered CLF control core, trigger_monitor and traffic_meter nodes.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "lyapet = lyapet_ros.cli.main:main",
            # the nodes: signals held while they load (lyapet_ros/nodes/console.py)
            "trigger_monitor = lyapet_ros.nodes.console:trigger_monitor",
            "traffic_meter = lyapet_ros.nodes.console:traffic_meter",
            "lossy_relay = lyapet_ros.nodes.console:lossy_relay",
        ],
        # systems of one's own by name (model: python, model_params.entry: NAME); any
        # installed package may register its own in this group
        "lyapet.systems": [
            "pendulum = lyapet_ros.examples.pendulum:make",
        ],
    },
)
