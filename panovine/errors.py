"""The one base of every failure a user can act on, so the command line needs one handler for all of them.

    class StoreError(UserError): ...        # a damaged store, a bad config, a port that is gone, ...

`str(err)` is one line that names the file, flag or device and what is wrong (a config check may give one
line per problem). The `panovine` command prints it without a traceback and exits with `exit_code`:
1 for data and resources (a damaged file, a lead that does not answer), 2 for usage (a bad option value,
an output path that cannot be written). Anything else that escapes a command is a bug in panovine: it
prints its traceback and asks to be reported.
"""

from __future__ import annotations

DATA = 1  # exit status: bad data, an unavailable resource, a fault during the work
USAGE = 2  # exit status: a bad option or argument (what argparse also exits with)


class UserError(Exception):
    """A failure the user can act on; `str()` says what and where in one line."""

    exit_code = DATA


class UsageError(UserError):
    """A bad option or argument, found after argument parsing (it names the flag)."""

    exit_code = USAGE
