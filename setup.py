"""ament_python package that also installs with plain pip (no ROS needed for the models, simulate, bench).

The requirement lists are plain literals: test/test_dependencies.py reads them
(without running setup) and checks every import of the package against them.
"""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "valve_emulators"

#: the shipped valves (valve_emulators/valves/<name>/, the same list as valve_emulators.valves.SHIPPED):
#: each is registered in the entry-point group and gets its node's console script from it
VALVES = ["brake_valve", "servo_valve", "ehpv", "epva"]
VALVE_ENTRY_POINTS = [f"{v} = valve_emulators.valves.{v}:VALVE" for v in VALVES]
NODES = [f"{v}_node = valve_emulators.valves.{v}:main" for v in VALVES] + [
    "can_bridge_node = valve_emulators.nodes.can_bridge_node:main",
]

#: what every command needs (docs/dependencies.md)
INSTALL_REQUIRES = [
    "numpy>=1.26",
    "scipy>=1.11",
    "numba>=0.59",
    "pyyaml>=6",
    "matplotlib>=3.7",
    "python-can>=4.2",
    "cantools>=39",
    "crccheck>=1.3",
    # simulate's and every CSV writer's exact shortest float text at C speed (simulate.write_csv)
    "orjson>=3.9",
]

EXTRAS_REQUIRE = {
    # the nodes, `up`, `record` and the testing kit without a ROS install: ROS 2 Jazzy as PyPI wheels
    # (with a ROS install from apt, rosdep installs these from package.xml instead)
    "ros": [
        "ros-jazzy-rclpy>=7.1",
        "ros-jazzy-rmw-fastrtps-cpp>=8.4",
        "ros-jazzy-std-msgs>=5.3",
        "ros-jazzy-sensor-msgs>=5.3",
        "ros-jazzy-diagnostic-msgs>=5.3",
        "ros-jazzy-std-srvs>=5.3",
    ],
    # `record` writes, `gap` reads rosbag2 bags (MCAP and sqlite3) without ROS
    "bags": ["rosbags>=0.10"],
    # the pytest plugin valve_emulators.testing
    "test": ["pytest>=8"],
}

ENTRY_POINTS = {
    "console_scripts": ["valve-emulators = valve_emulators.cli:main"] + NODES,
    "pytest11": ["valve_emulators.testing = valve_emulators.testing"],
    # a valve of your own registers here too (docs/adding-a-valve.md)
    "valve_emulators.valves": VALVE_ENTRY_POINTS,
    # can.Bus(interface="udp_loopback", channel="vcan0") from any python-can program (an ECU under test)
    "can.interface": ["udp_loopback = valve_emulators.can.udp:LoopbackUdpBus"],
}

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", sorted(glob("config/*.yaml") + glob("config/*.dbc"))),
        (f"share/{PACKAGE}/launch", sorted(glob("launch/*.launch.py"))),
    ],
    python_requires=">=3.10",
    install_requires=INSTALL_REQUIRES,
    extras_require=EXTRAS_REQUIRE,
    zip_safe=False,
    maintainer="valve_emulators developers",
    maintainer_email="dev@valve-emulators.invalid",
    description="Real-time HIL emulators of fluid-power valves for ROS 2 and CAN",
    license="Apache-2.0",  # LICENSE (picked up by setuptools)
    entry_points=ENTRY_POINTS,
)
