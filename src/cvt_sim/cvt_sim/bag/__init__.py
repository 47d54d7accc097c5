"""Bags: rosbag2 directories with one MCAP file, written and read without ROS."""

from .reader import BagError, RawMessage, Recovery, bag_counts, decoded_messages, mcap_file, raw_messages, recover
from .writer import BagStats, BagWriter, TopicInfo

__all__ = ["BagError", "BagStats", "BagWriter", "RawMessage", "Recovery", "TopicInfo", "bag_counts",
           "decoded_messages", "mcap_file", "raw_messages", "recover"]
