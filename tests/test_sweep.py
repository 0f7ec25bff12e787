"""``cospec sweep`` on a local Ray: the same results as single runs, a killed worker, resumes."""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from pathlib import Path

import pytest

from cospec.cli import main
from cospec.errors import ConfigError
from cospec.sweep import parse_seeds, run_resources
from cospec.sweep.layout import SweepDir
from cospec.sweep.progress import format_table, run_row

# Half cheetah with 200-step episodes, 32x32 networks, learning from step 300: two outer
# iterations (1200 + 400 steps) and two 1600-step baselines, about 20 s per run here.
TINY_CHEETAH = """\
name: tiny_cheetah
env_id: SafetyHalfCheetahVelocity-v1
signals:
  x: data.qpos[0]
  v_x: {source: "info:x_velocity", at_reset: "data.qvel[0]"}
template: "G(not(v_x > u_max))"
bounds: {u_max: [0.0, 5.0]}
true_params: {u_max: 1.0}
episode_length: 200
rollouts_per_iteration: 4
fit_n_init: 8
fit_budget: 16
scene: {kind: time, signal: v_x}
presets:
  quick:
    rl: {hidden_sizes: [32, 32], batch_size: 64, start_steps: 300, learning_starts: 300,
         torch_threads: 1, steps_per_epoch: 200}
    loop: {first_steps: 1200, later_steps: 400, max_iterations: 2, n_initial_safe: 3,
           n_initial_unsafe: 3, eval_episodes: 2, checkpoint_every: 400}
"""
SEEDS = (0, 1)
# both runs at once on 2 cores: one torch thread each, the env in the same process
SWEEP_ARGS = ["--env-cpus", "0", "--num-cpus", "2", "--quiet"]


@pytest.fixture(scope="module")
def tiny_case(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("case") / "tiny_cheetah.yaml"
    path.write_text(TINY_CHEETAH)
    return path


@pytest.fixture(scope="module")
def single_runs(tiny_case, tmp_path_factory) -> dict[int, dict]:
    """The summaries of the same runs made one by one with `cospec run`."""
    root = tmp_path_factory.mktemp("single")
    out = {}
    for seed in SEEDS:
        run_dir = root / f"s{seed}"
        argv = ["run", str(tiny_case), "--seed", str(seed), "--out", str(run_dir), "--quiet"]
        assert main(argv) == 0
        out[seed] = json.loads((run_dir / "summary.json").read_text())
    return out


def comparable(summary: dict) -> dict:
    """A summary less its wall time, the one field that depends on the machine's load."""
    return {k: v for k, v in summary.items() if k != "wall_time_s"}


def file_stamps(root: Path) -> dict[str, int]:
    return {str(p.relative_to(root)): p.stat().st_mtime_ns for p in root.rglob("*") if p.is_file()}


def test_seeds_and_resources():
    assert parse_seeds("0,1,2") == [0, 1, 2]
    assert parse_seeds("3-5,0, 4") == [0, 3, 4, 5]
    with pytest.raises(ConfigError, match="--seeds"):
        parse_seeds("a,b")
    with pytest.raises(ConfigError, match="no seed"):
        parse_seeds(",")

    class Cfg:
        threads = 2

    assert run_resources(Cfg()) == {"num_cpus": 3.0, "num_gpus": 0.0}  # threads + 1 for the env
    assert run_resources(Cfg(), env_cpus=0.5, gpus=0.25) == {"num_cpus": 2.5, "num_gpus": 0.25}
    Cfg.device = "cuda:0"  # the device setting to come: a whole GPU unless a share is given
    assert run_resources(Cfg())["num_gpus"] == 1.0
    with pytest.raises(ConfigError, match="--gpus-per-run"):
        run_resources(Cfg(), gpus=1.5)
    with pytest.raises(ConfigError, match="--env-cpus"):
        run_resources(Cfg(), env_cpus=-1)


@pytest.mark.parametrize(
    "argv, message",
    [
        (["sweep", "halfcheetah_velocity", "--labeler", "terminal"], "--labeler terminal"),
        (["sweep", "halfcheetah_velocity", "--seeds", "x"], "--seeds"),
        (["sweep", "nonexistent"], "unknown case 'nonexistent'"),
        (["sweep", "halfcheetah_velocity", "--set", "hidden_size=3"], "unknown field 'hidden_size'"),
        (["sweep", "halfcheetah_velocity", "--set", "batch_size=0"], "batch_size"),
        (["sweep", "halfcheetah_velocity", "--baseline-steps", "0"], "baseline_steps"),
    ],
)  # fmt: skip
def test_bad_sweep_input_gets_one_clear_line(tmp_path, capsys, argv, message):
    assert main([*argv, "--out", str(tmp_path / "sw")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("cospec: error: ") and message in err
    assert not (tmp_path / "sw").exists()


@pytest.mark.slow
def test_sweep_gives_the_summaries_of_single_runs(tiny_case, single_runs, tmp_path, capsys):
    out = tmp_path / "sweep"
    assert main(["sweep", str(tiny_case), "--seeds", "0,1", "--out", str(out), *SWEEP_ARGS]) == 0
    for seed in SEEDS:
        got = json.loads((out / f"tiny_cheetah-s{seed}" / "summary.json").read_text())
        assert comparable(got) == comparable(single_runs[seed])
    assert single_runs[0]["learned_params"] != single_runs[1]["learned_params"]  # seeds differ
    # the two ran side by side: each started before the other finished
    sd = SweepDir(out)
    st = [sd.read_status(f"tiny_cheetah-s{seed}") for seed in SEEDS]
    assert st[0]["started"] < st[1]["finished"] and st[1]["started"] < st[0]["finished"]
    assert all(s["attempt"] == 1 and s["state"] == "done" for s in st)
    rows = [run_row(sd, f"tiny_cheetah-s{seed}") for seed in SEEDS]
    assert [r["state"] for r in rows] == ["done", "done"]
    assert rows[0]["env_steps"] == 1_600 + 2 * 1_600  # ours' two iterations, then two baselines
    table = format_table(rows)
    assert table.splitlines()[0].split() == ["run", "state", "iteration", "alpha", "env", "steps",
                                             "elapsed"]  # fmt: skip
    last = single_runs[1]["alpha_per_iteration"][-1]  # None: that iteration asked queries
    assert ("-" if last is None else f"{last:.2f}") in table.splitlines()[2].split()

    # the same sweep again redoes nothing
    stamps = file_stamps(out / "tiny_cheetah-s0") | file_stamps(out / "tiny_cheetah-s1")
    capsys.readouterr()
    assert main(["sweep", str(tiny_case), "--seeds", "0,1", "--out", str(out), *SWEEP_ARGS]) == 0
    assert "nothing to do" in capsys.readouterr().out
    assert file_stamps(out / "tiny_cheetah-s0") | file_stamps(out / "tiny_cheetah-s1") == stamps
    # ... and other settings for the same directory are refused, naming what differs
    assert main(["sweep", str(tiny_case), "--seeds", "0", "--out", str(out),
                 "--first-steps", "999", *SWEEP_ARGS]) == 2  # fmt: skip
    assert "first_steps=1200 (this sweep: 999)" in capsys.readouterr().err

    # the report over seeds
    assert main(["report", str(out)]) == 0
    tables = (out / "report" / "tables.md").read_text()
    assert "seeds [0, 1]" in tables and "±" in tables and "| u_max |" in tables
    agg = json.loads((out / "report" / "tiny_cheetah" / "aggregate.json").read_text())
    ret = [single_runs[s]["methods"]["ours"]["episode_return"] for s in SEEDS]
    assert agg["methods"]["ours"]["episode_return"]["mean"] == pytest.approx(sum(ret) / 2)
    assert agg["methods"]["ours"]["episode_return"]["n"] == 2
    for name in ("bo_learning_curves", "policy_learning_curves", "safe_traces",
                 "alpha_per_iteration"):  # fmt: skip
        assert (out / "report" / "tiny_cheetah" / f"{name}.png").stat().st_size > 10_000


class Killer(threading.Thread):
    """SIGKILLs the worker of ``run`` once that run has written its first training checkpoint."""

    def __init__(self, sweep: Path, run: str, timeout_s: float = 240.0):
        super().__init__(daemon=True)
        self.sd, self.run_name, self.timeout_s = SweepDir(sweep), run, timeout_s
        self.killed_pid: int | None = None
        self.killed_at_steps: int | None = None

    def run(self) -> None:
        ckpt = self.sd.run(self.run_name) / "iter_001" / "train" / "checkpoint.pt"
        deadline = time.monotonic() + self.timeout_s
        while time.monotonic() < deadline:
            status = self.sd.read_status(self.run_name) or {}
            if ckpt.exists() and status.get("state") == "running":
                self.killed_pid = status["pid"]
                os.kill(self.killed_pid, signal.SIGKILL)
                return
            time.sleep(0.02)


@pytest.fixture
def cluster():
    """A Ray cluster of two nodes on this machine, started apart from the sweep: a head that
    runs no task and one node with 2 CPUs (Ray's own multi-node test harness)."""
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    from ray.cluster_utils import Cluster

    c = Cluster(initialize_head=True, head_node_args={"num_cpus": 0})
    c.add_node(num_cpus=2)
    yield c
    c.shutdown()


@pytest.mark.slow
def test_a_killed_worker_is_retried_from_its_checkpoint(tiny_case, single_runs, tmp_path, cluster):
    out = tmp_path / "sweep"
    killer = Killer(out, "tiny_cheetah-s1")
    killer.start()
    argv = ["sweep", str(tiny_case), "--seeds", "1", "--out", str(out), "--address",
            cluster.address, "--env-cpus", "0", "--quiet"]  # fmt: skip
    assert main(argv) == 0  # the sweep joins the running cluster
    killer.join()
    assert killer.killed_pid is not None, "the worker was never killed"
    got = json.loads((out / "tiny_cheetah-s1" / "summary.json").read_text())
    assert comparable(got) == comparable(single_runs[1])
    status = SweepDir(out).read_status("tiny_cheetah-s1")
    assert status["attempt"] == 2 and status["pid"] != killer.killed_pid
    log = SweepDir(out).log("tiny_cheetah-s1").read_text()
    assert "attempt 2" in log
    assert "continuing iter_001 from its checkpoint at" in log  # not retrained from step 0
    import ray

    assert not ray.is_initialized()  # the driver left the cluster (the fixture stops it)


def test_run_options_become_the_settings_of_each_run(tiny_case):
    from cospec.cli import build_parser
    from cospec.cli.run_cmd import settings_from_args

    argv = ["sweep", str(tiny_case), "--baseline-steps", "700", "--set", "hidden_sizes=(16,16)",
            "--set", "torch_threads=2", "--checkpoint-every", "300", "--no-warm-start"]  # fmt: skip
    args = build_parser().parse_args(argv)
    s = settings_from_args(args, str(tiny_case), seed=4)
    assert (s.seed, s.baseline_steps, s.checkpoint_every, s.warm_start) == (4, 700, 300, False)
    assert s.first_steps == 1200  # the case's own quick values stay where no option is given
    cfg = s.rl_config()
    assert cfg.hidden_sizes == (16, 16) and cfg.batch_size == 64
    assert run_resources(cfg)["num_cpus"] == 3.0  # two torch threads + one for the env


@pytest.mark.slow
def test_a_failing_run_is_named_and_not_retried(tmp_path, capsys):
    # every initial trace safe: under the paper's stop rule (alpha alone) the run stops at once
    # with "nothing to learn" (a ConfigError); cospec's rule would go on to pin the spec down
    case = tmp_path / "all_safe.yaml"
    case.write_text(TINY_CHEETAH.replace("name: tiny_cheetah", "name: all_safe")
                    .replace("n_initial_unsafe: 3", "n_initial_unsafe: 0"))  # fmt: skip
    out = tmp_path / "sweep"
    args = ["sweep", str(case), "--seeds", "0", "--out", str(out), "--paper-rules", *SWEEP_ARGS]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "1 run(s) failed (all_safe-s0)" in err and "logs" in err
    status = SweepDir(out).read_status("all_safe-s0")
    assert status["state"] == "failed" and status["attempt"] == 1  # an error of the run: no retry
    assert "nothing to learn" in SweepDir(out).log("all_safe-s0").read_text()


def test_live_table_redraws_in_place_on_a_terminal():
    import io

    from cospec.sweep.progress import LiveTable

    class Terminal(io.StringIO):
        def isatty(self) -> bool:
            return True

    row = {"run": "circle-s0", "state": "running: loop", "iteration": 1, "alpha": None,
           "env_steps": 1500, "elapsed": 75.0}  # fmt: skip
    term = Terminal()
    table = LiveTable(term)
    table.show([row])
    table.show([{**row, "iteration": 2, "alpha": 0.5}])
    first, second = term.getvalue().split("\x1b[2F\x1b[J")  # up over header + one row, clear
    assert "circle-s0  running: loop  1          -      1,500      1m15s" in first
    assert "0.50" in second and "\x1b" not in second
    log = io.StringIO()  # not a terminal: printed again only when something but time changes
    table = LiveTable(log)
    table.show([row])
    table.show([{**row, "env_steps": 1600, "elapsed": 80.0}])
    table.show([{**row, "state": "done"}])
    assert log.getvalue().count("circle-s0") == 2
