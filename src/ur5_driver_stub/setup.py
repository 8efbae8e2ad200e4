"""ament_python package ur5_driver_stub: executables land in lib/ur5_driver_stub for `ros2 run`."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "ur5_driver_stub"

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
    description="Stand-in for the Universal Robots ROS 2 driver: limits, watchdog, forward position controller topic.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "ur5_driver_stub = ur5_driver_stub.driver_node:main",
        ],
    },
)
