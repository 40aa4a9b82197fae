"""Files: the PoseStamped CDR codec (`cdr`), reading rosbag2 bags (`bag`, the reader; `bag_stream`,
its per-file streams; `mcap_read`, fault-tolerant MCAP reading; `bag_files`, the storage files
behind a BAG argument and .db3 recovery; `errors`, their `BagError`), the one bag writer (`bag_writer`), the result YAML
(`result`), its human-facing text (`result_text`) and comparison (`compare`), the named
calibrations (`named`), the URDF / xacro exports (`urdf`), the PNG report (`report`). Imports `core` and `data`.
"""
