"""How scripts refuse bad input and stop: one line on stderr and a non-zero exit, never a traceback."""

import signal
import sys


class UserError(Exception):
    """An error caused by the user's input (a flag, a file); its message is shown as one line."""


def exit_with_error(message: str, code: int = 2):
    print(f"error: {message}", file=sys.stderr)
    raise SystemExit(code)


def warn(message: str):
    print(f"warning: {message}", file=sys.stderr)


def run_command(main, args, check_args=None, stopped_message: str = "stopped"):
    """Run main(args) as a command: bad input (UserError) and a stop (Ctrl-C, or SIGTERM as from kill or a
    scheduler) each end in one line, not a traceback; a stop unwinds, so logs are flushed and closed."""
    signal.signal(signal.SIGTERM, _raise_keyboard_interrupt)
    try:
        if check_args is not None:
            check_args(args)
        return main(args)
    except UserError as e:
        exit_with_error(str(e))
    except KeyboardInterrupt:
        exit_with_error(stopped_message, 130)


def _raise_keyboard_interrupt(signum, frame):
    raise KeyboardInterrupt
