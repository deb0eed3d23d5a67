"""The persistent compilation cache: where it lives, how it is switched off, and that a second
process reads back what the first compiled (each run in a fresh subprocess: the cache is global
JAX state)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from subdiv_jax import compilation_cache as cc

ROOT = Path(__file__).resolve().parents[1]

# Compiles one plan application and reports the cache directory and the cache hits JAX recorded.
SCRIPT = """
import json, jax, numpy as np, subdiv_jax as sj
hits = []
jax.monitoring.register_event_listener(lambda name, **kw: hits.append(name) if name.endswith("cache_hits") else None)
directory = sj.use_compilation_cache()
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)
v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]])
p = sj.plan([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]], "loop", 2)
jax.block_until_ready(jax.jit(lambda plan, x: plan(x))(p, v))
print(json.dumps(dict(directory=None if directory is None else str(directory), hits=len(hits))))
"""


def _run(env_value) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in (cc.ENV, "XDG_CACHE_HOME")}
    if env_value is not None:
        env[cc.ENV] = env_value
    out = subprocess.run([sys.executable, "-c", SCRIPT], env=env, cwd=ROOT, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_second_process_reads_back_the_compiled_program(tmp_path):
    first = _run(str(tmp_path / "xla"))
    assert first["directory"] == str(tmp_path / "xla")
    assert first["hits"] == 0
    assert any((tmp_path / "xla").iterdir()), "nothing was written to the cache"
    second = _run(str(tmp_path / "xla"))
    assert second["hits"] >= 1


def test_switched_off_by_the_environment():
    assert _run("off")["directory"] is None


@pytest.mark.parametrize("value", ["", "off", "0", "No"])
def test_off_values(monkeypatch, value):
    monkeypatch.setenv(cc.ENV, value)
    assert cc.default_directory() is None


def test_default_directory_follows_xdg(monkeypatch, tmp_path):
    monkeypatch.delenv(cc.ENV, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert cc.default_directory() == tmp_path / "subdiv_jax" / "xla"
    monkeypatch.setenv(cc.ENV, str(tmp_path / "mine"))
    assert cc.default_directory() == tmp_path / "mine"
