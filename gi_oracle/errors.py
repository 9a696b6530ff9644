"""The two ways a command ends early, with the exit codes of contract §5."""


class UsageError(Exception):
    """Unusable input (a bad scene file, a missing image, a wrong option): exit 2 with this message."""

    exit_code = 2


class CheckFailed(Exception):
    """A check ran and failed: exit 1 with this message."""

    exit_code = 1
