"""Ctrl-C while the ``subdiv`` command starts (importing JAX takes seconds): one line, exit 130.

Imported first by the package. When the process is the ``subdiv`` command (``subdiv ...`` or
``python -m subdiv_jax``), SIGINT ends it at once with ``subdiv: interrupted`` until the command's
own handling takes over (:func:`subdiv_jax.cli.main` calls :func:`command_started`); nothing has
been written yet at that point. A subcommand imports JAX later (the package does not), under the
same rule (:func:`import_guarded`): an interrupt inside JAX's import can crash the process or be
swallowed by its garbage-collector callback. In any other process nothing changes.
"""

from __future__ import annotations

import importlib
import os
import signal
import sys
import threading

EXIT_INTERRUPTED = 130


def _is_command() -> bool:
    # While ``python -m subdiv_jax`` imports the package, sys.argv[0] is still "-m".
    argv0 = sys.argv[0] if sys.argv else ""
    return argv0 == "-m" or os.path.basename(argv0) == "subdiv"


def _interrupted(signum, frame) -> None:
    print("subdiv: interrupted", file=sys.stderr, flush=True)
    os._exit(EXIT_INTERRUPTED)


_COMMAND = False  # whether this process is the command (set when the package is imported)


def guard_start_up() -> None:
    """Make Ctrl-C end the command cleanly while it imports (main thread of the command only)."""
    global _COMMAND
    if _is_command() and threading.current_thread() is threading.main_thread():
        _COMMAND = True
        signal.signal(signal.SIGINT, _interrupted)


def import_guarded(*modules: str) -> None:
    """Import ``modules`` (a subcommand's JAX-based ones, before it writes anything) with Ctrl-C
    ending the command at once, as while it starts; elsewhere a plain import."""
    guard = _COMMAND and threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGINT, _interrupted) if guard else None
    try:
        for name in modules:
            importlib.import_module(name)
    finally:
        if guard:
            signal.signal(signal.SIGINT, previous)


def command_started() -> None:
    """Give Ctrl-C back to Python (a ``KeyboardInterrupt`` the command handles)."""
    if threading.current_thread() is threading.main_thread() and signal.getsignal(signal.SIGINT) is _interrupted:
        signal.signal(signal.SIGINT, signal.default_int_handler)
