"""Exceptions that carry a message meant for the user (the CLI prints them without a traceback)."""


class YohoError(Exception):
    """Base class for errors yoho reports to the user."""


class InputError(YohoError, ValueError):
    """Bad input: missing file, unknown format, empty or non-finite points, too few points."""


class DegenerateScanError(InputError):
    """A cloud that is valid input but has too little usable geometry to describe: too few
    points after voxel downsampling, or too few keypoints with non-planar neighbourhoods. A
    merge leaves such a scan out with this message (:func:`yoho.multiway.merge_scans`);
    registering it alone is an error."""
