"""ament_python package voice_rag: executables land in lib/voice_rag for `ros2 run`."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "voice_rag"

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
    description="Voiceprint identification and the personal knowledge store (Voice RAG).",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "voice_rag_node = voice_rag.voice_rag_node:main",
            "voice_profiles = voice_rag.cli:main",
        ],
    },
)
