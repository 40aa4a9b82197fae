"""Start the calibration node (``ros2 launch axbycz_calib calibrate.launch.py``).

Arguments:
  params_file       the node's parameters (default: the installed config/calibration.yaml)
  namespace         the node's namespace (default: none)
  use_sim_time      true: stamps and the node clock follow /clock (default: false)
  calibration_name  store each result under this name (default: as the params file says)
  <key>_source, <key>_tf_parent, <key>_tf_child for key sensor_robot, marker_robot, tracker:
                    where A, C, B come from and the tf frames they are looked up between
                    (default: as the params file says); set, they override the file
  rviz              true: also start rviz2 on the node's markers and results (default: false)

The params file is checked before the node starts: a missing, unreadable or refused file
(or argument) is one line naming it, and nothing starts. A section ``axbycz_calibration:``
names the node in the root namespace only (rcl matches sections by full name); with a
namespace the node is handed a copy whose section is ``/**/axbycz_calibration`` (any
namespace), and errors name the file given. rviz gets a copy of rviz/calibration.rviz whose
topics are the node's in its namespace and whose fixed frame is the sensor base frame.

Ctrl-C stops it cleanly (exit 0, every captured sample on disk), however many SIGINT or
SIGTERM reach it. See docs/ROS.md.
"""

import os
import re
import tempfile

from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

from axbycz_calib.data.params import NODE_NAME, launch_params_file, node_fqn
from launch import LaunchDescription

#: Launch arguments passed on as parameters when set ('' = as the params file says).
PARAM_ARGS = ("calibration_name", *(f"{key}_{what}" for key in ("sensor_robot", "marker_robot", "tracker")
                                   for what in ("source", "tf_parent", "tf_child")))


def rviz_config(template: str, fqn: str, fixed_frame: str) -> str:
    """A copy of the rviz config `template` showing node `fqn`'s topics in `fixed_frame`."""
    with open(template, encoding="utf-8") as f:
        text = f.read()
    text = text.replace(f"/{NODE_NAME}/", f"{fqn}/")
    text = re.sub(r"(?m)^(\s*Fixed Frame:) .*$", lambda m: f"{m.group(1)} {fixed_frame}", text)
    with tempfile.NamedTemporaryFile("w", prefix="axbycz_rviz_", suffix=".rviz", delete=False) as out:
        out.write(text)
    return out.name


def _nodes(context):
    namespace = LaunchConfiguration("namespace").perform(context)
    overrides = {k: v for k in PARAM_ARGS if (v := LaunchConfiguration(k).perform(context))}
    params_file, settings = launch_params_file(LaunchConfiguration("params_file").perform(context), namespace,
                                               overrides)
    nodes = [Node(
        package="axbycz_calib",
        executable="calibration_node",
        name=NODE_NAME,
        namespace=namespace,
        parameters=[params_file, {"use_sim_time": LaunchConfiguration("use_sim_time"), **overrides}],
        output="screen",
    )]
    if LaunchConfiguration("rviz").perform(context) == "true":
        share = FindPackageShare("axbycz_calib").perform(context)
        config = rviz_config(os.path.join(share, "rviz", "calibration.rviz"), node_fqn(namespace),
                             settings.sensor_base_frame)
        nodes.append(Node(package="rviz2", executable="rviz2", arguments=["-d", config],
                          parameters=[{"use_sim_time": LaunchConfiguration("use_sim_time")}], output="screen"))
    return nodes


def generate_launch_description() -> LaunchDescription:
    default_params = PathJoinSubstitution([FindPackageShare("axbycz_calib"), "config", "calibration.yaml"])
    return LaunchDescription([
        DeclareLaunchArgument("params_file", default_value=default_params,
                              description="params file of node axbycz_calibration"),
        DeclareLaunchArgument("namespace", default_value="", description="namespace of the node ('' = none)"),
        DeclareLaunchArgument("use_sim_time", default_value="false", choices=["true", "false"],
                              description="follow /clock"),
        *(DeclareLaunchArgument(k, default_value="", description=f"parameter {k} ('' = as the params file says)")
          for k in PARAM_ARGS),
        DeclareLaunchArgument("rviz", default_value="false", choices=["true", "false"],
                              description="also start rviz2 with rviz/calibration.rviz"),
        OpaqueFunction(function=_nodes),
    ])
