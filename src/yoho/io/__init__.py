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
    LARGE_CLOUD_POINTS,
    SUPPORTED_SUFFIXES,
    check_writable,
    count_points,
    iter_point_chunks,
    make_folder,
    read_point_cloud,
    read_voxelised,
    validate_points,
    write_ply,
)

__all__ = [
    "LogRecord", "read_info", "read_log", "read_transform", "write_info", "write_log",
    "write_transform", "SUPPORTED_SUFFIXES", "read_point_cloud", "validate_points", "write_ply",
    "LARGE_CLOUD_POINTS", "check_writable", "count_points", "iter_point_chunks", "make_folder",
    "read_voxelised",
]
