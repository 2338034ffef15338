"""The error raised for bad dataset input."""


class DatasetError(ValueError):
    """A dataset file is missing, unreadable or malformed. The message names the file (and line)."""


class StreamEnded(Exception):
    """A streamed source (a camera's recording played back) has no more frames, before the count
    it announced: the run ends there, normally."""


def read_text_lines(path, what: str = "text file") -> list[str]:
    """The lines of a UTF-8 text file; unreadable (a folder, a symlink loop, no permission) or not
    UTF-8 text is a DatasetError naming the file and what was expected."""
    try:
        with open(path, encoding="utf-8") as fh:
            return fh.readlines()
    except UnicodeDecodeError as exc:
        raise DatasetError(f"{path}: expected a UTF-8 {what}, found byte 0x{exc.object[exc.start]:02x} "
                           f"at offset {exc.start}") from None
    except OSError as exc:
        raise DatasetError(f"{path}: cannot read {what} ({exc.strerror or exc})") from None
