# Calibrating from what a real cell publishes (docs/ROS.md section 14): two arms through
# robot_state_publisher (joint transforms on /tf, fixed links on /tf_static) and a tag
# detector (apriltag_ros) publishing the tag on /tf. Only what differs from
# config/calibration.yaml is set here; `ros2 run axbycz_calib axbycz_offline --info BAG`
# lists a recording's tree.
#   ros2 run axbycz_calib calibration_node --ros-args --params-file tf_cell.yaml
#   ros2 run axbycz_calib axbycz_offline BAG --params tf_cell.yaml
axbycz_calibration:
  ros__parameters:
    # A: the robot carrying the camera, base -> tool flange (looked up over every joint)
    sensor_robot_source: "tf"
    sensor_robot_tf_parent: "left_base_link"
    sensor_robot_tf_child: "left_tool0"
    # C: the robot carrying the tag
    marker_robot_source: "tf"
    marker_robot_tf_parent: "right_base_link"
    marker_robot_tf_child: "right_tool0"
    # B: camera -> detected tag (through the camera driver's own static links)
    tracker_source: "tf"
    tracker_tf_parent: "camera_link"
    tracker_tf_child: "tag36h11:0"
    # X, Y, Z go on /tf_static between the ends of the three chains (left_base_link ->
    # right_base_link, left_tool0 -> camera_link, right_tool0 -> ...) ...
    # ... but for Z's child: the detected tag frame already has the camera as parent, so
    # the calibrated tag pose on the flange is a frame of its own.
    tool_frame: "tag_on_flange"
