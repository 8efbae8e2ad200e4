"""ament_python package vlas_policy: executables land in lib/vlas_policy for `ros2 run`."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "vlas_policy"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={PACKAGE: ["data/*", "data/**/*"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml")),
        # The shipped default checkpoint (policy_node's default `checkpoint`).
        (f"share/{PACKAGE}/checkpoints/default", glob("checkpoints/default/*")),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    description="VLAS policy model, training, policy_node and the action detokenizer with ruckig smoothing.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "policy_node = vlas_policy.policy_node:main",
            "detokenizer_node = vlas_policy.detokenizer_node:main",
        ],
    },
)
