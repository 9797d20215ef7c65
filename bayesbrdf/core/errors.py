"""The two kinds of failure the command line distinguishes (DESIGN §8)."""

__all__ = ["BadInput", "WorkFailed"]


class BadInput(ValueError):
    """Bad input, usage or an unreachable service, detected before any work starts (exit 2).

    The message is one line: what is wrong, where, and how to fix it.
    """


class WorkFailed(RuntimeError):
    """A failure during work (exit 1)."""
