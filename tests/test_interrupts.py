"""Ctrl-C on the command: at any moment (start-up, planning, the device computation) the process
ends with exit status 130 and one line, never a crash or a traceback, and an existing output is
left as it was (or, when the signal comes after the work, replaced by a complete file)."""

import os
import signal
import subprocess
import sys
import time

import pytest

from subdiv_jax.io import demo_mesh_path  # noqa: F401  (the package imports cleanly here)

SPOT_CAGE = os.path.join(os.path.dirname(__file__), "..", "subdiv_jax", "data", "spot_control_mesh.obj")


@pytest.mark.parametrize("delay", [0.3, 2.5, 6.0])
def test_interrupted_refine_exits_130_with_one_line(tmp_path, delay):
    out = tmp_path / "out.obj"
    out.write_text("OLD")
    env = dict(os.environ, SUBDIV_JAX_CACHE="off", JAX_PLATFORMS="cpu")
    proc = subprocess.Popen(
        [sys.executable, "-m", "subdiv_jax", "refine", SPOT_CAGE, "--scheme", "catmull_clark",
         "--levels", "5", "-o", str(out), "-q"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
    )
    time.sleep(delay)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=300)
    assert proc.returncode in (0, 130), (proc.returncode, stderr[-2000:])
    assert "Traceback" not in stderr and "Segmentation" not in stderr
    if proc.returncode == 130:
        assert stderr.strip().splitlines()[-1] == "subdiv: interrupted"
        assert len([line for line in stderr.splitlines() if line.strip()]) == 1, stderr
        assert out.read_text() == "OLD"
    else:  # the signal came after the work: a complete output
        assert out.read_text().count("\nf ") > 100_000


def test_a_late_interrupt_is_ignored_once_the_work_is_done(monkeypatch):
    """After ``main`` has returned a normal status, ``run_command`` ignores SIGINT: Python's
    shutdown restores the system default, under which a late Ctrl-C killed the finished command
    silently (exit -2, seen once in CI at a 6 s interrupt)."""
    from subdiv_jax import cli

    before = signal.getsignal(signal.SIGINT)
    monkeypatch.setattr(cli, "main", lambda: 0)
    try:
        with pytest.raises(SystemExit) as done:
            cli.run_command()
        assert done.value.code == 0
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, before)


def test_import_guarded_is_a_plain_import_outside_the_command():
    """``import_guarded`` switches Ctrl-C to the start-up rule only in the command's process
    (refine, analyze and the JAX-based fit methods import JAX under it); here it just imports."""
    from subdiv_jax.startup import import_guarded

    before = signal.getsignal(signal.SIGINT)
    import_guarded("json", "subdiv_jax.mesh")
    assert signal.getsignal(signal.SIGINT) is before and "subdiv_jax.mesh" in sys.modules
