"""The error raised for bad dataset input."""


class DatasetError(ValueError):
    """A dataset file is missing, unreadable or malformed. The message names the file (and line)."""
