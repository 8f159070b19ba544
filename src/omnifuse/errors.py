"""The one exception type that reaches a user as a single clear line."""


class OmnifuseError(Exception):
    """A user-facing error: bad input, a missing file, an unusable log.

    The command line prints ``omnifuse: error: <message>`` and exits non-zero, with no traceback.
    The message names the file, and where it applies the track and the key.
    """


class SingularLayoutError(OmnifuseError):
    """The tracks' constraints do not determine the body twist (e.g. every track has the same tan(delta))."""
