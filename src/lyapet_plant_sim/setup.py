"""ament_python package lyapet_plant_sim."""
from glob import glob

from setuptools import find_packages, setup

package_name = "lyapet_plant_sim"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", sorted(glob("../../config/*.yaml"))),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="lyapet maintainers",
    maintainer_email="maintainers@lyapet.dev",
    description="Plant models and the plant_sim ROS 2 node of lyapet.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "plant_sim = lyapet_plant_sim.plant_sim_node:main",
        ],
    },
)
