"""User-facing errors: one clear line naming the file, field or option and what was expected."""


class HilError(Exception):
    """An error the CLI prints as one line (``error: ...``) and exits non-zero, no traceback."""
