"""Start the calibration node (``ros2 launch axbycz_calib calibrate.launch.py``).

Arguments:
  params_file   the node's parameters (default: the installed config/calibration.yaml)
  namespace     the node's namespace (default: none)
  use_sim_time  true: stamps and the node clock follow /clock (default: false)

A params file's section ``axbycz_calibration:`` names the node in the root namespace only
(rcl matches sections by full name); with a namespace the node is handed a copy whose
section is ``/**/axbycz_calibration`` (any namespace), written next to launch_ros' own
temporary params files.

Ctrl-C stops it cleanly (exit 0, every captured sample on disk), however many SIGINT or
SIGTERM reach it. See docs/ROS.md.
"""

import tempfile

import yaml
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

from launch import LaunchDescription

NODE_NAME = "axbycz_calibration"


def _for_any_namespace(params_file: str) -> str:
    """`params_file`, or a copy with its root-namespace section made '/**/axbycz_calibration'."""
    with open(params_file, encoding="utf-8") as f:
        doc = yaml.safe_load(f)
    if not isinstance(doc, dict) or not any(str(k).strip() in (NODE_NAME, "/" + NODE_NAME) for k in doc):
        return params_file  # the node says what is wrong with it
    doc = {(f"/**/{NODE_NAME}" if str(k).strip() in (NODE_NAME, "/" + NODE_NAME) else k): v for k, v in doc.items()}
    with tempfile.NamedTemporaryFile("w", prefix="launch_params_axbycz_", suffix=".yaml", delete=False) as out:
        yaml.safe_dump(doc, out, sort_keys=False)
    return out.name


def _node(context):
    params_file = LaunchConfiguration("params_file").perform(context)
    namespace = LaunchConfiguration("namespace").perform(context)
    if namespace.strip("/"):
        params_file = _for_any_namespace(params_file)
    return [Node(
        package="axbycz_calib",
        executable="calibration_node",
        name=NODE_NAME,
        namespace=namespace,
        parameters=[params_file, {"use_sim_time": LaunchConfiguration("use_sim_time")}],
        output="screen",
    )]


def generate_launch_description() -> LaunchDescription:
    default_params = PathJoinSubstitution([FindPackageShare("axbycz_calib"), "config", "calibration.yaml"])
    return LaunchDescription([
        DeclareLaunchArgument("params_file", default_value=default_params,
                              description="params file of node axbycz_calibration"),
        DeclareLaunchArgument("namespace", default_value="", description="namespace of the node ('' = none)"),
        DeclareLaunchArgument("use_sim_time", default_value="false", choices=["true", "false"],
                              description="follow /clock"),
        OpaqueFunction(function=_node),
    ])
