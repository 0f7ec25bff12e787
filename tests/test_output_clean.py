"""A real cospec command prints no third-party notice, warning or teardown traceback."""

from __future__ import annotations

import json
import os
import subprocess
import sys


def test_a_small_run_leaves_standard_error_empty(tmp_path):
    """One outer iteration on half cheetah, as its own process: it imports Safety-Gymnasium (the
    gymnasium-robotics notice), fits with BoTorch (gpytorch's torch.jit.script warning), renders
    animations (MuJoCo's EGL renderer, which tracebacks when freed at interpreter exit) and writes
    the report (matplotlib's empty-legend warning). None of it may reach the user."""
    out = tmp_path / "run"
    argv = ["run", "halfcheetah_velocity", "--out", str(out), "--max-iterations", "1",
            "--first-steps", "300", "--rollouts", "2", "--eval-episodes", "1",
            "--animate", "200", "--no-baselines", "--quiet"]  # fmt: skip
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONWARNINGS", "MPLBACKEND")}
    proc = subprocess.run(
        [sys.executable, "-m", "cospec", *argv],
        capture_output=True,
        text=True,
        timeout=300,
        env={**env, "MPLBACKEND": "Agg"},
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""
    assert "learned:" in proc.stdout
    assert sorted(p.name for p in (out / "to_label" / "iter_001" / "anim").iterdir()) == [
        "trace_001.gif",
        "trace_002.gif",
    ]
    assert json.loads((out / "summary.json").read_text())["case"] == "halfcheetah_velocity"


def test_starting_a_local_ray_cluster_prints_nothing(tmp_path):
    """Baselines beside the loop and sweeps start a local Ray; Ray's notice that token
    authentication is on (which it keeps) must not reach the user, nor anything else."""
    code = (
        "import ray\n"
        "from cospec.raycluster import connect\n"
        "assert connect(None, 1)\n"
        "assert ray.get(ray.remote(lambda: 6 * 7).remote()) == 42\n"
        "ray.shutdown()\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONWARNINGS", "RAY_AUTH_MODE")}
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=180, env=env
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""
