"""Exceptions that carry a message meant for the user (the CLI prints them without a traceback)."""


class YohoError(Exception):
    """Base class for errors yoho reports to the user."""


class InputError(YohoError, ValueError):
    """Bad input: missing file, unknown format, empty or non-finite points, too few points."""
