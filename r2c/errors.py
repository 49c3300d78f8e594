"""The one exception type the CLI turns into a single clear sentence and a non-zero exit."""

from __future__ import annotations


class R2CError(Exception):
    """A user-facing error: bad input, missing files, broken recipes.

    The message is one sentence that says what is wrong and, where it helps, what to do.
    The CLI prints it without a traceback and exits with status 2.
    """
