"""Files: the PoseStamped CDR codec, rosbag2 reading (with damage recovery) and writing, the
result YAML and its human-facing forms, the PNG report. Imports `core` and `data`.
"""
