"""User-facing errors: one line, naming the file (or key) and the problem."""


class JointmapError(Exception):
    """Base class for errors shown to users as a single line (no traceback)."""


class InputError(JointmapError):
    """A bad input file: missing, unreadable, empty, corrupt, non-finite coordinates."""


class ConfigError(JointmapError):
    """A bad configuration value or site-table row."""
