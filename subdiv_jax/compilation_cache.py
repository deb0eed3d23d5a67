"""A persistent cache of compiled programs, so that a second run of the same sizes skips XLA.

JAX compiles every jitted program on first use; on a CPU a fit's solver costs a few seconds of
that, every run. :func:`use_compilation_cache` switches on JAX's own persistent compilation cache
(``jax_compilation_cache_dir``) in a per-user directory, so that a program compiled once (a plan
of one mesh size, a fit's solver for one cage and scan size) is read back by later runs. The
``subdiv`` command does this for every subcommand; a library user opts in by calling it.

The directory is, in order: the ``path`` argument, the ``SUBDIV_JAX_CACHE`` environment variable
(``off`` or an empty value switches the cache off), ``$XDG_CACHE_HOME/subdiv_jax/xla``, then
``~/.cache/subdiv_jax/xla``. A cache directory the user has already given JAX is left as it is.
Entries are keyed by JAX on the program, its shapes, the JAX version and the device, so a stale
entry is never used; deleting the directory is always safe. Before JAX is imported the cache is
set through JAX's own environment variables (read when it is imported), so a command that never
needs JAX does not import it.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

#: Environment variable naming the cache directory (``off`` or empty: no cache).
ENV = "SUBDIV_JAX_CACHE"
#: Programs that compile faster than this (seconds) are not written to the cache.
MIN_COMPILE_SECONDS = 0.2
# The environment variables JAX reads these two settings from when it is imported.
_JAX_ENV = dict(dir="JAX_COMPILATION_CACHE_DIR", min_seconds="JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS")


def default_directory() -> Path | None:
    """The cache directory :func:`use_compilation_cache` picks without an argument (``None``: off)."""
    value = os.environ.get(ENV)
    if value is not None:
        return None if value.strip().lower() in ("", "off", "0", "false", "no") else Path(value).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "subdiv_jax" / "xla"


def use_compilation_cache(path: str | os.PathLike | None = None) -> Path | None:
    """Switch on JAX's persistent compilation cache; returns the directory in use (``None``: off).

    Does nothing when JAX already has a cache directory (``jax_compilation_cache_dir``), or when
    the directory cannot be created (a read-only home, say): the cache only ever saves time.
    """
    jax = sys.modules.get("jax")
    current = jax.config.jax_compilation_cache_dir if jax is not None else os.environ.get(_JAX_ENV["dir"])
    if current:
        return Path(current)
    directory = Path(path).expanduser() if path is not None else default_directory()
    if directory is None:
        return None
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    if jax is not None:
        jax.config.update("jax_compilation_cache_dir", str(directory))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_SECONDS)
    else:
        os.environ[_JAX_ENV["dir"]] = str(directory)
        os.environ[_JAX_ENV["min_seconds"]] = str(MIN_COMPILE_SECONDS)
    return directory
