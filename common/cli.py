"""How scripts refuse bad input: one line on stderr and a non-zero exit, never a traceback."""

import sys


class UserError(Exception):
    """An error caused by the user's input (a flag, a file); its message is shown as one line."""


def exit_with_error(message: str, code: int = 2):
    print(f"error: {message}", file=sys.stderr)
    raise SystemExit(code)


def warn(message: str):
    print(f"warning: {message}", file=sys.stderr)


def run_command(main, args, check_args=None, stopped_message: str = "stopped"):
    """Run main(args) as a command: bad input (UserError) and Ctrl-C each end in one line, not a traceback."""
    try:
        if check_args is not None:
            check_args(args)
        return main(args)
    except UserError as e:
        exit_with_error(str(e))
    except KeyboardInterrupt:
        exit_with_error(stopped_message, 130)
