"""Decimal text of integer arrays, byte for byte what Python's ``%d`` writes, built with numpy
instead of one Python string per number: the face rows of the OBJ writer.

Integers are cut into groups of four decimal digits, each looked up in a table of the ASCII
digits of ``0000`` to ``9999`` (one ``uint32`` per entry); leading zeros are masked out. (The
vertex rows stay Python's ``%.17g``: a numpy layout of its digits, decimal points, exponents and
trailing zeros measured slower than Python on a million coordinates.)
"""

from __future__ import annotations

import functools

import numpy as np


def integer_rows(prefix: bytes, a) -> bytes:
    """``(prefix + " %d" * k + "\\n") % row`` for every row of the non-negative integers
    ``a [R, k]``, joined."""
    a = np.asarray(a, dtype=np.int64)
    if a.ndim != 2:
        raise ValueError(f"integer_rows takes an [R, k] array, got shape {a.shape}")
    if a.size and a.min() < 0:
        raise ValueError("integer_rows takes non-negative integers")
    r, k = a.shape
    w = len(str(int(a.max()) if a.size else 0))  # the widest number's digits
    digits = np.ones(a.shape, dtype=np.int8)  # each number's
    for i in range(1, w):
        digits += a >= 10**i
    text = np.empty((r, len(prefix) + k * (w + 1) + 1), dtype=np.uint8)
    keep = np.ones(text.shape, dtype=bool)
    text[:, : len(prefix)] = np.frombuffer(prefix, dtype=np.uint8)
    text[:, -1] = ord("\n")
    body = text[:, len(prefix) : -1].reshape(r, k, w + 1)
    body[:, :, 0] = ord(" ")
    body[:, :, 1:] = _groups(a.reshape(-1), -(-w // 4))[:, -w:].reshape(r, k, w)
    keep[:, len(prefix) : -1].reshape(r, k, w + 1)[:, :, 1:] = np.arange(w) >= (w - digits)[:, :, None]
    return text[keep].tobytes()


def _groups(a: np.ndarray, groups: int) -> np.ndarray:
    """``[N, 4 groups]`` ASCII digits of integers ``0 <= a < 10^(4 groups)``, zero-padded."""
    out = np.empty((len(a), groups), dtype=np.uint32)
    rest = a
    for g in range(groups - 1, -1, -1):
        up = rest // 10_000
        out[:, g] = _table()[rest - 10_000 * up]
        rest = up
    return out.view(np.uint8).reshape(len(a), 4 * groups)


@functools.cache
def _table() -> np.ndarray:
    """``[10000]`` uint32 whose four bytes are the ASCII digits of ``0000`` to ``9999``."""
    i = np.arange(10_000)
    digits = np.stack([i // 1000, i // 100 % 10, i // 10 % 10, i % 10], axis=1) + ord("0")
    return np.ascontiguousarray(digits.astype(np.uint8)).view(np.uint32).reshape(-1)
