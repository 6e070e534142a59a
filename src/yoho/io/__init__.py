"""File input and output: point clouds, 3DMatch logs, transforms."""

from yoho.io.logs import (
    LogRecord,
    read_info,
    read_log,
    read_transform,
    write_info,
    write_log,
    write_transform,
)
from yoho.io.pointclouds import (
    SUPPORTED_SUFFIXES,
    read_point_cloud,
    validate_points,
    write_ply,
)

__all__ = [
    "LogRecord", "read_info", "read_log", "read_transform", "write_info", "write_log",
    "write_transform", "SUPPORTED_SUFFIXES", "read_point_cloud", "validate_points", "write_ply",
]
