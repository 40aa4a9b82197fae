"""data.cell_pairs: the marker robots the ``marker_robots`` parameter names, their streams
(defaults and overrides) and frames, and its one-line refusals."""

from __future__ import annotations

import pytest

from axbycz_calib.core.errors import InputError
from axbycz_calib.data.cell_pairs import cell_frames, marker_robot_names, robot_settings, robot_streams
from axbycz_calib.data.params import Settings


def test_names_and_default_streams():
    assert marker_robot_names("") == ["marker_robot"]  # one robot: today's node
    assert marker_robot_names(" left , right ") == ["marker_robot", "left", "right"]
    assert robot_streams("left") == ("/left/flange_pose", "/tracker/left/marker_pose", "left_base")


def test_overrides_of_topics_and_base_frame():
    text = "left:/l_arm/ee_pose:/ndi/left:l_base_link, right::/ndi/right"
    assert marker_robot_names(text) == ["marker_robot", "left", "right"]
    assert robot_streams("left", text) == ("/l_arm/ee_pose", "/ndi/left", "l_base_link")
    assert robot_streams("right", text) == ("/right/flange_pose", "/ndi/right", "right_base")
    s = Settings.from_params({"marker_robots": text, "samples_file": "", "output_file": ""})
    r = robot_settings(s, "left")
    assert (r.marker_robot_pose_topic, r.tracker_pose_topic, r.marker_base_frame) == \
        ("/l_arm/ee_pose", "/ndi/left", "l_base_link")
    assert r.samples_file == "" and r.sensor_robot_pose_topic == s.sensor_robot_pose_topic
    frames = cell_frames(s)
    assert frames["left"] == {"marker_base_frame": "l_base_link", "marker_flange_frame": "left_flange",
                              "tool_frame": "left_marker"}
    assert frames["right"]["marker_base_frame"] == "right_base"
    assert frames["marker_robot"]["marker_base_frame"] == s.marker_base_frame


@pytest.mark.parametrize("text, line", [
    ("2left", "marker_robots: '2left' is not a robot name (letters, digits, '_'; a letter first)"),
    ("left, left", "marker_robots: left named twice ('marker_robot' is the params' own robot)"),
    ("marker_robot", "marker_robots: marker_robot named twice ('marker_robot' is the params' own robot)"),
    ("left:/a:/b:c:d", "marker_robots: 'left:/a:/b:c:d': name[:flange_topic[:tracker_topic[:base_frame]]], "
                       "got 5 fields"),
])
def test_bad_marker_robots_is_one_line(text, line):
    with pytest.raises(InputError) as exc:
        marker_robot_names(text)
    assert str(exc.value) == line
