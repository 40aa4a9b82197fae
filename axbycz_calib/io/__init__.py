"""Files: the PoseStamped CDR codec (`cdr`), reading rosbag2 bags (`bag`, with the storage
files and damaged-file recovery in `bag_files`), the one bag writer (`bag_writer`), the
result YAML (`result`) and its human-facing text (`result_text`), the PNG report
(`report`). Imports `core` and `data`.
"""
