"""How scripts refuse bad input and stop: one line on stderr and a non-zero exit, never a traceback."""

import contextlib
import io
import math
import re
import signal
import sys

import numpy as np


class UserError(Exception):
    """An error caused by the user's input (a flag, a file); its message is shown as one line."""


class RunError(Exception):
    """A run that went wrong while running (a non-finite loss, weight or reward): shown as one line, exit 1."""


class GridDrained(Exception):
    """A grid drained by SIGUSR1 ended with runs it never started: shown as one line, exit 75 (EX_TEMPFAIL: run it again)."""


def exit_with_error(message: str, code: int = 2):
    print(f"error: {message}", file=sys.stderr)
    raise SystemExit(code)


def warn(message: str):
    print(f"warning: {message}", file=sys.stderr)


def flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def parse_args(args_cls, argv=None, default=None):
    """tyro.cli(args_cls), with a parse error (unknown flag, bad value, invalid choice) told in one line.

    default: an args_cls instance whose values are the flags' defaults (what --help shows).
    """
    import tyro

    captured = io.StringIO()
    try:
        with contextlib.redirect_stderr(captured):
            return tyro.cli(args_cls, args=argv, default=default)
    except SystemExit as e:
        if e.code in (0, None):
            sys.stderr.write(captured.getvalue())
            raise
        # tyro draws a box: a title, the message, a rule, a pointer to --help; keep the message
        lines = [re.sub(r"^[\s│╭╮╰╯─-]+|[\s│╭╮╰╯─-]+$", "", line) for line in captured.getvalue().splitlines()]
        lines = [line for line in lines if line]
        message = " ".join(line for line in lines[1:] if not line.startswith("For full helptext") and "--help" not in line)
        exit_with_error(message or " ".join(lines) or "could not parse the command line", 2)


def env_id_in(argv: list, default: str) -> str:
    """The --env-id given on the command line (tyro's spellings), else default."""
    for i, arg in enumerate(argv):
        if arg in ("--env-id", "--env_id") and i + 1 < len(argv):
            return argv[i + 1]
        if arg.startswith(("--env-id=", "--env_id=")):
            return arg.split("=", 1)[1]
    return default


def parse_with_preset(args_cls, presets: dict, argv=None):
    """The flags, with --env-id's preset (presets[env_id], a dict of field values) as their defaults; an env without one
    keeps args_cls's own defaults, said in one line (not when nothing is trained: --evaluate, --import-sb3)."""
    argv = sys.argv[1:] if argv is None else argv
    env_id = env_id_in(argv, args_cls.env_id)
    if env_id not in presets and not any(a.split("=")[0] in ("--evaluate", "--import-sb3", "--import_sb3") for a in argv):
        warn(f"no tuned preset for {env_id} (there are: {', '.join(presets)}); its flags default to {args_cls.env_id}'s settings")
    return parse_args(args_cls, argv, default=args_cls(env_id=env_id, **presets.get(env_id, {})))


SEED_MAX = 2**32 - 1  # numpy's and the envs' seeds are 32-bit


def check_flags(args, positive=(), non_negative=(), unit_interval=()):
    """UserError for the first flag out of its range; every float flag must be finite (None passes), every seed flag (seed,
    seeds, *_seed) in 0..2**32 - 1."""
    for name, value in vars(args).items():
        values = value if isinstance(value, (tuple, list)) else (value,)
        if any(isinstance(v, float) and not math.isfinite(v) for v in values):
            raise UserError(f"{flag(name)} must be a finite number, not {value}")
        if name in ("seed", "seeds") or name.endswith("_seed"):
            bad = [v for v in values if isinstance(v, int) and not 0 <= v <= SEED_MAX]
            if bad:
                raise UserError(f"{flag(name)} must be in 0..{SEED_MAX}, not {bad[0]}")
    rules = [(positive, lambda v: v > 0, "> 0"), (non_negative, lambda v: v >= 0, ">= 0"),
             (unit_interval, lambda v: 0 <= v <= 1, "in [0, 1]")]
    for names, ok, wanted in rules:
        for name in names:
            value = getattr(args, name)
            if value is not None and not ok(value):
                raise UserError(f"{flag(name)} must be {wanted}, not {value}")


def check_finite(what: str, values, global_step: int, hint: str = "", seed: int | None = None, seeds: int = 1):
    """RunError when values (a number, numpy array or tensor) hold a NaN or an infinity: a run must never
    go on, or end looking normal, after that. seed: whose values they are, in a process of several seeds (all stop)."""
    finite = bool(np.isfinite(values).all()) if not hasattr(values, "isfinite") else bool(values.isfinite().all())
    if not finite:
        where = "" if seed is None or seeds == 1 else f" (seed {seed}); every seed of this process is stopped"
        raise RunError(f"non-finite {what} at step {global_step}{where or '; the run is stopped'}" + (f" ({hint})" if hint else ""))


# A stop (Ctrl-C, SIGTERM) only sets this flag; the loops check it at safe points with raise_if_stopped().
# Raising from the handler itself could land inside a C destructor (Box2D's) and be swallowed there.
_stop_requested = False


def _request_stop(signum, frame):
    global _stop_requested
    if _stop_requested:  # a second signal: the user insists, stop at once
        raise KeyboardInterrupt
    _stop_requested = True


def stop_requested() -> bool:
    return _stop_requested


# SIGUSR1 asks a grid to drain (start nothing more, let the running finish); any command records it and goes on.
_drain_requested = False


def _request_drain(signum, frame):
    global _drain_requested
    _drain_requested = True


def drain_requested() -> bool:
    return _drain_requested


def raise_if_stopped():
    """At a safe point of a loop: unwind as a stop if a signal asked for one."""
    if _stop_requested:
        raise KeyboardInterrupt


def run_command(main, args, check_args=None, stopped_message: str = "stopped"):
    """Run main(args) as a command: bad input (UserError), a failed run (RunError), a file system error and a
    stop (Ctrl-C, or SIGTERM as from kill or a scheduler) each end in one line, not a traceback; a stop
    unwinds, so logs are flushed and closed."""
    signal.signal(signal.SIGTERM, _request_stop)
    signal.signal(signal.SIGUSR1, _request_drain)  # never its default, which would kill the process wherever it is
    if signal.getsignal(signal.SIGINT) is not signal.SIG_IGN:  # leave an inherited "ignore" as it is
        signal.signal(signal.SIGINT, _request_stop)
    np.seterr(over="ignore", invalid="ignore")  # no warning lines: check_finite stops a run on such values, in one line
    try:
        if check_args is not None:
            check_args(args)
        return main(args)
    except UserError as e:
        exit_with_error(str(e))
    except RunError as e:
        exit_with_error(str(e), 1)
    except GridDrained as e:
        exit_with_error(str(e), 75)
    except OSError as e:  # a full disk, a read-only or vanished folder: what and where, in one line
        exit_with_error(f"{e.strerror or type(e).__name__}: {e.filename or e}", 1)
    except KeyboardInterrupt:
        exit_with_error(stopped_message, 130)
