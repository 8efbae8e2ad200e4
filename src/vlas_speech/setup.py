"""ament_python package vlas_speech: executables land in lib/vlas_speech for `ros2 run`."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "vlas_speech"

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
    description="Audio capture with voice activity segmentation, espeak-ng synthesis and the shared speech frontend.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "audio_capture = vlas_speech.audio_capture_node:main",
            "speak = vlas_speech.speak:main",
        ],
    },
)
