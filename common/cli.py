"""How scripts refuse bad input: one line on stderr and a non-zero exit, never a traceback."""

import sys


class UserError(Exception):
    """An error caused by the user's input (a flag, a file); its message is shown as one line."""


def exit_with_error(message: str, code: int = 2):
    print(f"error: {message}", file=sys.stderr)
    raise SystemExit(code)


def warn(message: str):
    print(f"warning: {message}", file=sys.stderr)
