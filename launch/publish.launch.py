"""Publish a stored calibration at boot (``ros2 launch axbycz_calib publish.launch.py result:=NAME``).

Arguments:
  result     a result YAML path, or the name of a calibration stored by the calibration
             node's ``calibration_name`` ($ROS_HOME/axbycz_calib/<name>.yaml)
  publish    which of X, Y, Z go on /tf_static (default XYZ; e.g. XZ when Y is in the URDF)
  namespace  the node's namespace (default: none)

``axbycz_publish`` latches the transforms on /tf_static (and the three
PoseWithCovarianceStamped topics) and keeps running; a missing or unreadable result is one
line and exit 2. See docs/ROS.md.
"""

from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue

from launch import LaunchDescription


def generate_launch_description() -> LaunchDescription:
    return LaunchDescription([
        DeclareLaunchArgument("result", description="result YAML path, or a stored calibration's name"),
        DeclareLaunchArgument("publish", default_value="XYZ", description="which of X, Y, Z to publish"),
        DeclareLaunchArgument("namespace", default_value="", description="namespace of the node ('' = none)"),
        Node(
            package="axbycz_calib",
            executable="axbycz_publish",
            name="axbycz_publish",
            namespace=LaunchConfiguration("namespace"),
            parameters=[{"result": ParameterValue(LaunchConfiguration("result"), value_type=str),
                         "publish": ParameterValue(LaunchConfiguration("publish"), value_type=str)}],
            output="screen",
        ),
    ])
