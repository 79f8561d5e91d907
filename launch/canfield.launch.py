"""Bring up the Canfield joint: CAN bridge, controller, fault monitor, optional simulator.

Each node runs in its own process, in one namespace (default ``/canfield``). The CAN
bridge is a managed (lifecycle) node: by default it configures and activates itself
(its ``autostart`` parameter) as ``ros2 run`` does; ``bridge_autostart:=false`` leaves it
unconfigured for ``ros2 lifecycle set`` or a lifecycle manager. The launch file logs
the transitions it sees (launch_ros ``OnStateTransition``).

Examples (full ROS 2 Jazzy install, after ``colcon build`` and sourcing the workspace)::

    # simulated drives on a multicast virtual CAN bus (no hardware)
    ros2 launch canfield_ros canfield.launch.py
    # simulated drives on real SocketCAN vcan0 (scripts/vcan_up.sh first)
    ros2 launch canfield_ros canfield.launch.py can_interface:=socketcan can_channel:=vcan0
    # real drives on can0
    ros2 launch canfield_ros canfield.launch.py sim:=false can_interface:=socketcan can_channel:=can0
    # the bridge left unconfigured, then brought up by hand
    ros2 launch canfield_ros canfield.launch.py bridge_autostart:=false
    ros2 lifecycle set /canfield/can_bridge configure
    ros2 lifecycle set /canfield/can_bridge activate
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, LogInfo, RegisterEventHandler
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import LifecycleNode, Node
from launch_ros.event_handlers import OnStateTransition
from launch_ros.parameter_descriptions import ParameterValue
from launch_ros.substitutions import FindPackageShare


def generate_launch_description() -> LaunchDescription:
    sim = LaunchConfiguration("sim")
    namespace = LaunchConfiguration("namespace")
    config_dir = LaunchConfiguration("config_dir")
    bus = {
        "can_interface": LaunchConfiguration("can_interface"),
        "can_channel": LaunchConfiguration("can_channel"),
        "can_bitrate": LaunchConfiguration("can_bitrate"),
    }

    def config(name: str) -> PathJoinSubstitution:
        return PathJoinSubstitution([config_dir, name])

    # Shared wildcard files first; the node's own file next; launch arguments (a wildcard
    # dict) last, so that they override can_bus.yaml.
    shared = [config("geometry.yaml"), config("drives.yaml"), config("can_bus.yaml")]

    arguments = [
        DeclareLaunchArgument("sim", default_value="true",
                              description="start the CiA 402 drive simulator (drive_sim)"),
        DeclareLaunchArgument("namespace", default_value="canfield",
                              description="namespace of every node"),
        DeclareLaunchArgument("can_interface", default_value="udp_multicast",
                              description="python-can interface: socketcan, udp_multicast "
                                          "(simulation across processes) or virtual"),
        DeclareLaunchArgument("can_channel", default_value="239.74.163.2",
                              description="CAN channel: vcan0/can0 for socketcan, an IPv4 "
                                          "multicast group for udp_multicast"),
        DeclareLaunchArgument("can_bitrate", default_value="1000000",
                              description="bit rate in bit/s (real interfaces)"),
        DeclareLaunchArgument("config_dir",
                              default_value=PathJoinSubstitution(
                                  [FindPackageShare("canfield_ros"), "config"]),
                              description="folder with geometry.yaml, drives.yaml, "
                                          "can_bus.yaml and one YAML per node"),
        DeclareLaunchArgument("fault_monitor", default_value="true",
                              description="start the fault monitor"),
        DeclareLaunchArgument("bridge_autostart", default_value="true",
                              description="true: the CAN bridge configures and activates "
                                          "itself (drives disabled until its ~/enable); "
                                          "false: it stays unconfigured for ros2 lifecycle "
                                          "set"),
    ]

    # The bridge is a lifecycle node: launch_ros watches its transition_event topic and
    # can send it ChangeState events (launch_ros.events.lifecycle.ChangeState).
    bridge = LifecycleNode(
        package="canfield_ros", executable="can_bridge", name="can_bridge",
        namespace=namespace, output="screen",
        parameters=[*shared, config("can_bridge.yaml"), bus,
                    {"autostart": ParameterValue(LaunchConfiguration("bridge_autostart"),
                                                 value_type=bool)}],
    )
    transitions = [
        RegisterEventHandler(OnStateTransition(
            target_lifecycle_node=bridge, goal_state=goal,
            entities=[LogInfo(msg=f"can_bridge is {goal}")]))
        for goal in ("inactive", "active", "unconfigured", "finalized")
    ]

    nodes = [
        Node(
            package="canfield_ros", executable="drive_sim", name="drive_sim",
            namespace=namespace, output="screen", condition=IfCondition(sim),
            parameters=[*shared, config("drive_sim.yaml"), bus],
        ),
        bridge,
        Node(
            package="canfield_ros", executable="controller", name="controller",
            namespace=namespace, output="screen",
            parameters=[*shared, config("controller.yaml")],
        ),
        Node(
            package="canfield_ros", executable="fault_monitor", name="fault_monitor",
            namespace=namespace, output="screen",
            condition=IfCondition(LaunchConfiguration("fault_monitor")),
            parameters=[*shared, config("fault_monitor.yaml")],
        ),
    ]
    return LaunchDescription([*arguments, *transitions, *nodes])
