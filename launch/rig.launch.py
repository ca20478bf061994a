"""``ros2 launch valve_emulators rig.launch.py [rig:=RIG.yaml]`` on a full ROS 2 install.

Built at launch time from the same rig file as ``valve-emulators up`` (through
:func:`rig_nodes`, which the tests compare with the supervisor's command
lines), so the two cannot drift apart. ``ros2 launch`` restarts nothing;
use ``valve-emulators up`` for supervision.
"""

from __future__ import annotations

from typing import Any


def rig_nodes(rig_path: str) -> list[dict[str, Any]]:
    """The node processes of a rig file: package, executable, namespace, ros_arguments."""
    from valve_emulators.rig.config import load_rig
    from valve_emulators.rig.supervisor import node_processes

    specs, _warnings = node_processes(load_rig(rig_path))
    return [{"package": "valve_emulators", "executable": s.executable, "namespace": s.namespace or "",
             "ros_arguments": s.ros_arguments[1:]} for s in specs]  # Node() adds --ros-args itself


def generate_launch_description() -> Any:  # pragma: no cover - needs ros2 launch
    from launch import LaunchDescription
    from launch.actions import DeclareLaunchArgument, OpaqueFunction
    from launch.substitutions import LaunchConfiguration
    from launch_ros.actions import Node

    def nodes(context: Any) -> list:
        path = LaunchConfiguration("rig").perform(context)
        return [Node(package=n["package"], executable=n["executable"], output="screen",
                     ros_arguments=n["ros_arguments"]) for n in rig_nodes(path)]

    return LaunchDescription([
        DeclareLaunchArgument("rig", default_value="rig_default.yaml",
                              description="rig file (a path, or a name in valve_emulators' config directory)"),
        OpaqueFunction(function=nodes),
    ])
