"""ament_python package vlas_description: executables land in lib/vlas_description for `ros2 run`."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "vlas_description"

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
    description="Robot descriptions (URDF, joint limits) of the UR5 and Franka Panda used by the sim, the detokenizer and the driver stub.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [],
    },
)
