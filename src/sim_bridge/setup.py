"""ament_python package sim_bridge: executables land in lib/sim_bridge for `ros2 run`."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "sim_bridge"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={PACKAGE: ["data/*", "data/**/*"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml")),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    description="pybullet manipulation cell: UR5 or Panda, randomized tabletop scene, task library, scripted experts.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "sim_node = sim_bridge.sim_node:main",
        ],
    },
)
