"""Drive logs: read any ROS 1 / rosbag2 (sqlite3, mcap) log as time-aligned SensorFrames, and write logs.

``open_log(paths, config) -> LogReplay`` (``frames``, ``iter_poses``, ``sweeps``, ``summary``, ``issues``);
``LogWriter`` writes the simulator's logs; ``decode_pointcloud2`` reads any PointCloud2 layout.
"""

from mapcheck.logs.issues import ReplayIssue
from mapcheck.logs.pointcloud import decode_pointcloud2, encode_pointcloud2
from mapcheck.logs.replay import LogReplay, open_log
from mapcheck.logs.roles import PRESETS
from mapcheck.logs.writer import LogWriter

__all__ = ["PRESETS", "LogReplay", "LogWriter", "ReplayIssue", "decode_pointcloud2", "encode_pointcloud2", "open_log"]
