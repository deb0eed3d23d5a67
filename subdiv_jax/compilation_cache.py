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
entry is never used; deleting the directory is always safe.
"""

from __future__ import annotations

import os
from pathlib import Path

import jax

#: Environment variable naming the cache directory (``off`` or empty: no cache).
ENV = "SUBDIV_JAX_CACHE"
#: Programs that compile faster than this (seconds) are not written to the cache.
MIN_COMPILE_SECONDS = 0.2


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
    current = jax.config.jax_compilation_cache_dir
    if current:
        return Path(current)
    directory = Path(path).expanduser() if path is not None else default_directory()
    if directory is None:
        return None
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    jax.config.update("jax_compilation_cache_dir", str(directory))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_SECONDS)
    return directory
