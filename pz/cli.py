"""How the command-line entry points stop.

Bad input and faults of the environment (a missing or unwritable folder, a full disk, an
unusable results file) end in one line on stderr that names the problem, and exit status 2;
``--debug`` anywhere on the command line adds the traceback. Ctrl-C exits 130 and SIGTERM 143,
both after the command has kept what it finished (the bench commands store each episode as it
ends). Anything else is a bug and keeps Python's traceback (exit 1).
"""

from __future__ import annotations

import signal
import sqlite3
import sys
import traceback
from collections.abc import Callable

from .config import ConfigError

EXIT_INPUT = 2  # bad input or an environment fault
EXIT_STOPPED = 1  # a run that stopped short (some episodes failed, a worker died)


class Terminated(KeyboardInterrupt):
    """SIGTERM (a scheduler, ``kill PID``), raised in the main thread so that it unwinds like Ctrl-C."""

    def __init__(self, signum: int = signal.SIGTERM):
        super().__init__(f"signal {signum}")
        self.signum = signum


def _raise_terminated(signum, frame) -> None:
    raise Terminated(signum)


def interrupt_status(err: KeyboardInterrupt) -> int:
    """130 for Ctrl-C, 128 + the signal for SIGTERM, as a shell reports a process the signal ended."""
    return 128 + err.signum if isinstance(err, Terminated) else 130


def faults() -> tuple[type[BaseException], ...]:
    """The exceptions that are bad input or the environment, not bugs."""
    from .sim.mesh import MeshLoadError

    return ConfigError, MeshLoadError, OSError, sqlite3.Error


def guarded(body: Callable[[list[str]], int], argv: list[str] | None = None, extra: tuple = ()) -> int:
    """Run ``body(argv)`` (argv without ``--debug``) with SIGTERM handled like Ctrl-C, turning
    bad input and environment faults (:func:`faults`, and ``extra``) into one line and exit 2."""
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv
    argv = [a for a in argv if a != "--debug"]
    try:
        previous = signal.signal(signal.SIGTERM, _raise_terminated)
    except ValueError:  # not the main thread (a test runner's worker): leave SIGTERM as it is
        previous = None
    try:
        return body(argv)
    except KeyboardInterrupt as err:
        if debug:
            traceback.print_exc()
        print("interrupted" if not isinstance(err, Terminated) else "terminated (SIGTERM)", file=sys.stderr)
        return interrupt_status(err)
    except (*faults(), *extra) as err:
        if debug:
            traceback.print_exc()
        print(f"error: {describe(err)}", file=sys.stderr)
        return EXIT_INPUT
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def describe(err: BaseException) -> str:
    """One line for an error: an OSError names its file and the system's reason."""
    if isinstance(err, OSError) and err.strerror:
        where = f" {err.filename}" if err.filename else ""
        return f"cannot use{where}: {err.strerror}"
    return str(err).strip() or type(err).__name__
