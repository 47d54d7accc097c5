"""ament_python package cvt_sim: exact switch-mode CVT model and its ROS 2 nodes."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "cvt_sim"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
        ("share/" + PACKAGE + "/config", glob("config/*.yaml")),
        ("share/" + PACKAGE + "/launch", glob("launch/*.launch.py")),
        ("share/" + PACKAGE + "/scenarios", glob("scenarios/*")),
    ],
    package_data={PACKAGE: ["py.typed", "data/*"], PACKAGE + ".viewing": ["*.json"]},
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="cvt_sim developers",
    maintainer_email="cvt_sim@example.com",
    description="Hardware-in-the-loop emulator of a switch-mode CVT.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "cvt-sim = cvt_sim.cli:main",
            "plant = cvt_sim.nodes.plant:main",
            "controller = cvt_sim.nodes.controller:main",
            "setpoint = cvt_sim.nodes.setpoint:main",
            "recorder = cvt_sim.nodes.recorder:main",
            "replay = cvt_sim.nodes.replay:main",
            "live_view = cvt_sim.nodes.live_view:main",
        ],
    },
)
