"""What importing costs: the package's names load on first use, and host-only work (a host plan,
the default fit, the ``subdiv fit`` command) never imports JAX, while float64 and the compilation
cache still reach JAX when something does import it. Each case runs in a fresh interpreter."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

import subdiv_jax as sj

ROOT = Path(__file__).resolve().parents[1]
DEVICE_MODULES = ("jax", "equinox", "optimistix", "lineax")


def _python(code: str, **env) -> dict:
    """Run ``code`` in a fresh interpreter; it prints one JSON line, returned."""
    environ = {k: v for k, v in os.environ.items() if k not in ("JAX_ENABLE_X64", "JAX_COMPILATION_CACHE_DIR")}
    environ.update(env)
    out = subprocess.run([sys.executable, "-c", code], env=environ, cwd=ROOT, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


LOADED = f"[m for m in {DEVICE_MODULES!r} if m in sys.modules]"


def test_importing_the_package_and_a_host_plan_load_no_jax():
    got = _python(f"""
import json, sys
import subdiv_jax as sj
first = {LOADED}
p = sj.host_plan([[0, 1, 2], [0, 2, 3], [0, 3, 1], [1, 3, 2]], "loop", 2)
topo = sj.build_topology(sj.as_faces(p.faces))
print(json.dumps(dict(first=first, after={LOADED}, shape=list(p.matrix().shape), faces=int(topo.n_faces),
                      loop="loop" in sj.schemes.SCHEMES)))
""")
    assert got == dict(first=[], after=[], shape=[34, 4], faces=64, loop=True)


def test_the_default_fit_and_the_command_load_no_jax(tmp_path):
    """``fitting.fit`` with its defaults (alternating, direct solve) and ``subdiv fit`` on a mesh
    scan (cage, fit, report, picture, files) run on the host only."""
    got = _python(f"""
import json, sys
import numpy as np
import fitting
from subdiv_jax.cli import main
rng = np.random.default_rng(0)
points = rng.normal(size=(800, 3))
points /= np.linalg.norm(points, axis=1, keepdims=True)
cube = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1.0]]) - 0.5
quads = [[0, 3, 2, 1], [4, 5, 6, 7], [0, 1, 5, 4], [1, 2, 6, 5], [2, 3, 7, 6], [3, 0, 4, 7]]
tris = [[a, b, c] for q in quads for a, b, c in ((q[0], q[1], q[2]), (q[0], q[2], q[3]))]
result = fitting.fit(points, cube, tris, "loop", 2, max_iterations=2, measure_result=True)
fit_loaded = {LOADED}
status = main(["fit", "--demo", "--cage", "100", "--levels", "1", "--iterations", "2", "--points", "2000", "-q",
               "-o", {str(tmp_path / "out")!r}])
print(json.dumps(dict(fit=fit_loaded, command={LOADED}, status=status, rms=result.report["metrics"]["scan_to_surface_rms"])))
""", SUBDIV_JAX_CACHE="off")
    assert got["fit"] == [] and got["command"] == [] and got["status"] == 0
    assert 0 < got["rms"] < 0.1
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["cage.obj", "report.json", "report.png", "surface.obj"]


@pytest.mark.parametrize("before", [False, True], ids=["jax imported inside", "jax imported before"])
def test_float64_reaches_jax_however_it_is_imported(before):
    """``subdiv_jax.precision.float64()``: weights are float64 inside, JAX computes in float64
    inside whether it was imported before or inside the block, and the caller's setting (off)
    comes back afterwards, in JAX and in the environment."""
    got = _python(f"""
import json, os, sys
{"import jax" if before else ""}
from subdiv_jax.precision import float64, weight_dtype
with float64():
    inside = str(weight_dtype(None))
    import jax, jax.numpy as jnp
    jax_inside = str(jnp.zeros(1).dtype)
print(json.dumps(dict(inside=inside, jax_inside=jax_inside, after=str(weight_dtype(None)),
                      flag=bool(jax.config.jax_enable_x64), env=os.environ.get("JAX_ENABLE_X64"))))
""")
    assert got == dict(inside="float64", jax_inside="float64", after="float32", flag=False, env=None)


def test_x64_from_the_environment_before_jax_is_imported():
    got = _python("""
import json
from subdiv_jax.precision import weight_dtype
print(json.dumps(dict(none=str(weight_dtype(None)), f32=str(weight_dtype("float32")))))
""", JAX_ENABLE_X64="true")
    assert got == dict(none="float64", f32="float32")
    with pytest.raises(AssertionError, match="JAX_ENABLE_X64 must be one of"):
        _python("import json; from subdiv_jax.precision import weight_dtype; weight_dtype(None); print('{}')",
                JAX_ENABLE_X64="maybe")


def test_compilation_cache_set_before_jax_is_imported(tmp_path):
    got = _python(f"""
import json, sys
import subdiv_jax as sj
directory = sj.use_compilation_cache({str(tmp_path / "xla")!r})
loaded = {LOADED}
import jax
print(json.dumps(dict(directory=str(directory), loaded=loaded, jax=jax.config.jax_compilation_cache_dir,
                      seconds=jax.config.jax_persistent_cache_min_compile_time_secs)))
""")
    assert got == dict(directory=str(tmp_path / "xla"), loaded=[], jax=str(tmp_path / "xla"), seconds=0.2)


def test_public_names_are_the_functions_after_their_modules_load():
    """``sj.plan`` stays the function when ``subdiv_jax.plan`` (the module) is imported, as with
    an eager ``from .plan import plan``; every name of ``__all__`` resolves; others raise."""
    import subdiv_jax.evaluator
    import subdiv_jax.host_plan
    import subdiv_jax.plan  # noqa: F401
    from subdiv_jax.plan import plan

    assert sj.plan is plan and callable(sj.host_plan) and callable(sj.evaluator)
    assert all(hasattr(sj, name) for name in sj.__all__)
    assert set(sj.__all__) <= set(dir(sj))
    assert callable(sj.io.load_mesh)  # a submodule read as an attribute, as before
    with pytest.raises(AttributeError, match="has no attribute 'no_such_name'"):
        sj.no_such_name  # noqa: B018
    # The same in a fresh interpreter, where the modules load before their names are read.
    got = _python("""
import json, inspect
import subdiv_jax.plan, subdiv_jax.host_plan, subdiv_jax.evaluator, subdiv_jax.subdivide
import subdiv_jax as sj
names = ("plan", "host_plan", "evaluator", "subdivide")
print(json.dumps({n: inspect.isfunction(getattr(sj, n)) for n in names}))
""")
    assert got == dict(plan=True, host_plan=True, evaluator=True, subdivide=True)
