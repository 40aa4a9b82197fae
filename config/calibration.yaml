# Parameters of node axbycz_calibration (generated from axbycz_calib/data/param_table.py; a
# test checks this file lists exactly those parameters with their defaults).
# Used by the live node:  ros2 run axbycz_calib calibration_node --ros-args --params-file config/calibration.yaml
# and by the replay:      axbycz_offline BAG --params config/calibration.yaml
# Doubles must be written with a decimal point (10.0, not 10): ROS refuses an integer for a double.
# [dyn] = may be changed at run time with `ros2 param set`.
axbycz_calibration:
  ros__parameters:

    # --- Input topics (PoseStamped, TransformStamped or PoseWithCovarianceStamped of geometry_msgs; header.frame_id is the parent frame)
    # A: pose of the sensor robot's hand (flange) in its base, T_sensorbase_hand
    sensor_robot_pose_topic: "/sensor_robot/flange_pose"
    # C: pose of the marker robot's flange in its base, T_markerbase_flange
    marker_robot_pose_topic: "/marker_robot/flange_pose"
    # B: pose of the marker (tool) seen by the tracker (eye), T_tracker_marker
    tracker_pose_topic: "/tracker/marker_pose"
    # [dyn] expected header.frame_id of A messages; others are dropped ('' = not checked)
    sensor_robot_frame_id: ""
    # [dyn] expected header.frame_id of C messages; others are dropped ('' = not checked)
    marker_robot_frame_id: ""
    # [dyn] expected header.frame_id of B messages; others are dropped ('' = not checked)
    tracker_frame_id: ""

    # --- Output frame names (X: sensor_hand -> eye, Y: sensor_base -> marker_base, Z: marker_flange -> tool); where a stream comes from tf, the frames it determines default to its chain ends and must equal them
    # base frame of the sensor robot (parent of Y; tf source: sensor_robot_tf_parent)
    sensor_base_frame: "sensor_base"
    # hand / flange frame of the sensor robot (parent of X; tf source: sensor_robot_tf_child)
    sensor_hand_frame: "sensor_hand"
    # frame of the tracker mounted on the sensor hand (child of X; tf source: tracker_tf_parent)
    eye_frame: "tracker"
    # base frame of the marker robot (child of Y; tf source: marker_robot_tf_parent)
    marker_base_frame: "marker_base"
    # flange frame of the marker robot (parent of Z; tf source: marker_robot_tf_child)
    marker_flange_frame: "marker_flange"
    # frame of the marker (tool) on the marker flange (child of Z)
    tool_frame: "marker"

    # --- Subscription QoS
    # reliability of the three subscriptions (and of /tf when a stream's source is tf); best_effort is needed for publishers using the sensor-data QoS profile (one of reliable | best_effort)
    qos_reliability: "reliable"
    # history depth of the three subscriptions (and of /tf when a stream's source is tf: at least 1000) (range [1, 100000])
    qos_depth: 100

    # --- Synchronization of the three streams
    # [dyn] stream whose stamps define the triplet times; the other two are interpolated there (one of tracker | sensor_robot | marker_robot)
    sync_reference: "tracker"
    # [dyn] [s] interpolate (slerp + linear) only between two samples at most this far apart; 0 = from each stream's measured rate (1.5 periods, at least 0.05 s: 0.15 s for a 10 Hz tree) (range [0, 10])
    max_interpolation_gap: 0.0
    # [dyn] [s] otherwise take the nearest sample if within this of the triplet time, else drop (range [0, 10])
    sync_tolerance: 0.01

    # --- Time offset of the tracker (stamps late by delta: a pose stamped t was measured at t - delta)
    # [s] known offset delta of the tracker's stamps, removed before synchronization; sign: the stamps are late by delta (a tracker pose stamped t was measured at t - delta) (range [-1, 1])
    time_offset: 0.0
    # [dyn] estimate the tracker's time offset as a 19th unknown of the joint fit (needs moving samples: capture_mode continuous; static samples leave it at time_offset)
    estimate_time_offset: false
    # [dyn] [s] the estimate is searched in time_offset +- this (range [0.001, 0.5])
    max_time_offset: 0.2

    # --- Capture policy (which moments become samples)
    # [dyn] auto: one averaged sample per still dwell; continuous: every synchronized triplet (thinned by the minimum change); manual: only on the ~/capture service (one of auto | continuous | manual)
    capture_mode: "auto"
    # [dyn] [deg/s] a stream is still while its angular speed stays below this (range [1e-06, 1000])
    still_rot_deg_s: 1.0
    # [dyn] [mm/s] a stream is still while its linear speed stays below this (range [1e-06, 100000])
    still_trans_mm_s: 5.0
    # [dyn] [s] speeds are measured over this time lag (longer: less sensitive to jitter; also the longest tracker time offset the stillness test absorbs) (range [0.001, 10])
    velocity_window: 0.25
    # [dyn] [s] auto: capture after all three streams were still this long; the sample is the average over that still window (range [0, 600])
    settle_time: 1.0
    # [dyn] [deg] capture again only after A or C rotated this much since the last sample ... (range [0, 180])
    min_rotation_deg: 10.0
    # [dyn] [mm] ... or A or C moved this far since the last sample (range [0, 1e+06])
    min_translation_mm: 50.0

    # --- Solver
    # [dyn] joint: SE(3) maximum-likelihood refinement (default); paper: Wu et al. 2016 Section II-C (one of joint | paper)
    method: "joint"
    # [dyn] closed-form initial value: enumerate (the paper's sign enumeration), kron (Kronecker form), hybrid (Kronecker fixes the signs, then the paper's system); auto chooses by sample count (one of auto | enumerate | kron | hybrid)
    init: "auto"
    # [dyn] outlier rejection: none, or ransac (paper Section IV-B) (one of none | ransac)
    robust: "none"
    # [dyn] RANSAC inlier test: chi2 (each residual against its own propagated covariance) or fixed (the two thresholds below) (one of chi2 | fixed)
    ransac_threshold: "chi2"
    # [dyn] [deg] fixed RANSAC threshold on the rotation of E_i (range [1e-06, 180])
    ransac_rot_threshold_deg: 1.5
    # [dyn] [mm] fixed RANSAC threshold on the translation of E_i (range [1e-06, 1e+06])
    ransac_trans_threshold_mm: 6.0
    # [dyn] before solving, try A, B, C inverted and say so when that fits far better
    check_conventions: true
    # [dyn] random seed of RANSAC and subset choices (-1 = not reproducible) (range [-1, 2.14748e+09])
    seed: 0

    # --- Measurement noise, 1-sigma per axis (all 0 = unknown: solver defaults scaled by the a-posteriori variance factor)
    # [dyn] [deg] rotation noise of A (sensor robot) (range [0, 90])
    noise_rot_a_deg: 0.0
    # [dyn] [mm] translation noise of A (range [0, 10000])
    noise_trans_a_mm: 0.0
    # [dyn] [deg] rotation noise of B (tracker) (range [0, 90])
    noise_rot_b_deg: 0.0
    # [dyn] [mm] translation noise of B (range [0, 10000])
    noise_trans_b_mm: 0.0
    # [dyn] [deg] rotation noise of C (marker robot) (range [0, 90])
    noise_rot_c_deg: 0.0
    # [dyn] [mm] translation noise of C (range [0, 10000])
    noise_trans_c_mm: 0.0
    # [dyn] [mm] noise of the tracker's point b (tracker_type: point, which needs this and the four of A and C, not noise_rot_b_deg or noise_trans_b_mm) (range [0, 10000])
    noise_point_b_mm: 0.0

    # --- Samples, output, housekeeping
    # [dyn] ~/calibrate refuses with fewer captured samples (range [3, 1e+06])
    min_samples: 10
    # captures beyond this many samples are refused (counted) (range [3, 1e+06])
    max_samples: 2000
    # every captured sample is appended (and fsync'ed) here; a relative path is under $ROS_HOME/axbycz_calib/<calibration_name, else the node name>/ (ROS_HOME defaults to ~/.ros); '' = keep them in memory only
    samples_file: "axbycz_samples.jsonl"
    # true: reload samples_file at start and keep appending; false: start empty (an existing file is moved to <samples_file>.bak)
    resume: false
    # [dyn] result YAML written after each successful calibration (a relative path: as samples_file's)
    output_file: "axbycz_result.yaml"
    # [dyn] publish X, Y, Z on /tf_static after a successful calibration
    publish_tf: true
    # [s] period of /diagnostics (range [0.01, 3600])
    diagnostics_period: 1.0

    # --- Guidance while collecting: the predicted 1-sigma after every capture, the next-motion hint
    # [dyn] [deg] target 1-sigma of the rotation of X, Y and Z: once every predicted sigma is below its target, the hint says enough samples (0 = no target) (range [0, 180])
    target_sigma_deg: 0.0
    # [dyn] [mm] target 1-sigma of the translation of X, Y and Z (0 = no target) (range [0, 1e+06])
    target_sigma_mm: 0.0
    # [dyn] calibrate by itself (as ~/calibrate) once every predicted sigma is below its target
    auto_calibrate: false
    # YAML file of flange pose pairs the cell can reach with the marker in the tracker's view (docs/ROS.md): the hint then names the one to go to next ('' = the hint is a flange motion)
    candidate_poses_file: ""
    # [dyn] the samples ~/list_samples lists, a Python slice of their indices: '-20:' the newest 20, '100:200' samples 100 to 199 ('' = every sample)
    list_samples_range: ""

    # --- Drift watch: is the calibration still true (docs/ROS.md, Drift watch)
    # [dyn] once there is a calibration, test every new sample for a step in X, Y or Z (the residuals against it, with its own uncertainty allowed for): /diagnostics drift.* and a log line whenever the state (ok, suspect, moved) changes
    drift_watch: true
    # the calibration watched and verified: a result file or a calibration name ('' = the node's own latest result)
    watch_result: ""
    # [dyn] report: say it (/diagnostics, the log, ~/verify); repair: refit the moved transform alone (as ~/repair) once its predicted 1-sigma is below target_sigma_deg / target_sigma_mm (20 samples after the change when no target is set) (one of report | repair)
    drift_action: "report"

    # --- Deployment: named calibrations, the cell's URDF
    # [dyn] also store every successful result as $ROS_HOME/axbycz_calib/<name>.yaml (ROS_HOME defaults to ~/.ros; written atomically, the previous one kept as <name>.prev.yaml), which `axbycz_publish result:=<name>` publishes at boot ('' = not stored)
    calibration_name: ""
    # [dyn] frame the cell's URDF places both robots in (e.g. world): at calibration time the node looks up y_parent_frame -> sensor_base_frame in tf and the result also carries T_yparent_markerbase = T_yparent_sensorbase * Y, with a xacro properties file and URDF origins ('' = the sensor base frame: Y only)
    y_parent_frame: ""
    # [dyn] T_yparent_sensorbase as 'x y z qx qy qz qw' (m; quaternion x, y, z, w) when it is not in tf (live) or in the bags' /tf_static (offline); when set, it is used instead of that lookup ('' = look it up)
    y_parent_transform: ""

    # --- Sources of A, B, C: a pose topic (three message types) or the tf tree
    # A comes from its topic (sensor_robot_pose_topic) or from tf (/tf and /tf_static, looked up sensor_robot_tf_parent -> sensor_robot_tf_child over as many hops as it takes) (one of topic | tf)
    sensor_robot_source: "topic"
    # topic source: the message type of sensor_robot_pose_topic; auto = the bag's type offline, the publisher's type live (the node waits for a publisher and says so) (one of auto | PoseStamped | TransformStamped | PoseWithCovarianceStamped)
    sensor_robot_msg_type: "auto"
    # tf source: parent frame of A (header.frame_id of its poses)
    sensor_robot_tf_parent: "sensor_base"
    # tf source: child frame of A
    sensor_robot_tf_child: "sensor_hand"
    # C comes from its topic (marker_robot_pose_topic) or from tf (/tf and /tf_static, looked up marker_robot_tf_parent -> marker_robot_tf_child over as many hops as it takes) (one of topic | tf)
    marker_robot_source: "topic"
    # topic source: the message type of marker_robot_pose_topic; auto = the bag's type offline, the publisher's type live (the node waits for a publisher and says so) (one of auto | PoseStamped | TransformStamped | PoseWithCovarianceStamped)
    marker_robot_msg_type: "auto"
    # tf source: parent frame of C (header.frame_id of its poses)
    marker_robot_tf_parent: "marker_base"
    # tf source: child frame of C
    marker_robot_tf_child: "marker_flange"
    # B comes from its topic (tracker_pose_topic) or from tf (/tf and /tf_static, looked up tracker_tf_parent -> tracker_tf_child over as many hops as it takes) (one of topic | tf)
    tracker_source: "topic"
    # topic source: the message type of tracker_pose_topic; auto = the bag's type offline, the publisher's type live (the node waits for a publisher and says so) (one of auto | PoseStamped | TransformStamped | PoseWithCovarianceStamped)
    tracker_msg_type: "auto"
    # tf source: parent frame of B (header.frame_id of its poses)
    tracker_tf_parent: "tracker"
    # tf source: child frame of B (the tracked marker frame: it must differ from tool_frame, Z's child, which the node publishes on /tf_static)
    tracker_tf_child: "marker_tracked"
    # [s] tf source: how long each dynamic edge of /tf is kept (static edges: the latest, always) (range [0.1, 3600])
    tf_buffer_s: 10.0
    # pose: the tracker measures the marker's pose (B); point: only its position b (a laser tracker's retro-reflector, one optical marker), geometry_msgs/PointStamped on tracker_pose_topic or the origin of tracker_tf_child; X, Y and the marker point z (Z's translation; its rotation is not calibrated) are solved, noise_point_b_mm is the point's sigma (one of pose | point)
    tracker_type: "pose"
