"""rosbag2-compatible MCAP bags: writer, reader, `atr play` and `atr record`.

The bag layer sits above the nodes and the core; it imports rclpy (message classes, QoS, the
serializer) but nothing from the rest of the project.
"""
from __future__ import annotations


class BagError(ValueError):
    """A bag cannot be read or written; the message names the file and the problem."""


__all__ = ["BagError"]
