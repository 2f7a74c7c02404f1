"""deckland: vision-based landing of a PX4 quadrotor on a moving platform."""

from setuptools import setup

setup(
    name="deckland",
    version="0.1.0",
    description="Vision-based autonomous quadrotor landing on a moving platform, for PX4 companions",
    long_description=open("README.md", encoding="utf-8").read(),
    long_description_content_type="text/markdown",
    license="BSD-3-Clause",
    python_requires=">=3.10",
    packages=[
        "companion",
        "companion.app",
        "companion.config",
        "companion.control",
        "companion.estimation",
        "companion.mission",
        "companion.planning",
        "companion.vision",
        "companion.ops",
        "px4_bridge",
        "sitl",
        "tools",
        "deckland_config",
    ],
    package_dir={"deckland_config": "config"},
    package_data={"deckland_config": ["*.yaml", "scenarios/*.yaml", "systemd/*"]},
    # what the companion computer needs (the Odroid): no jsbsim, no mavsdk
    install_requires=[
        "numpy>=1.24",
        "pymavlink>=2.4.40",
        "opencv-python-headless>=4.8",
        "filterpy>=1.4.5",
        "PyYAML>=6.0",
    ],
    extras_require={
        # simulation only: the PX4 emulator's dynamics, the independent MAVSDK client, plots
        "sim": ["jsbsim>=1.2", "mavsdk>=4.0", "matplotlib>=3.7"],
        # development: tests, linters, the independent QP solver for the planner tests
        "dev": ["pytest>=8", "hypothesis>=6.100", "ruff>=0.5", "mypy>=1.10", "scipy>=1.11", "types-PyYAML"],
    },
    entry_points={"console_scripts": ["deckland=companion.cli:main"]},
)
