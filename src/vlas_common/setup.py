"""ament_python package vlas_common: executables land in lib/vlas_common for `ros2 run`."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "vlas_common"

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
    description="Topic contract, QoS, status events, parameter schema and node/test helpers shared by every VLAS cell package.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [],
    },
)
