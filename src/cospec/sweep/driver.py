"""The sweep's driver: connect to Ray, submit each unfinished run as a task, show progress.

Ray schedules; cospec's run directories keep the state. A task that loses its worker (the
process dies, or its machine leaves the cluster) is retried by Ray up to ``max_retries`` times,
and the retry resumes the run from its last completed step and training checkpoint. An error
raised by the run itself (a bad setting, a diverged training) is not retried.
"""

from __future__ import annotations

import fcntl
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cospec.errors import ConfigError, CospecError
from cospec.raycluster import connect
from cospec.sweep.layout import SweepDir
from cospec.sweep.plan import PlannedRun
from cospec.sweep.progress import LiveTable, run_row


class SweepFailed(CospecError):
    """Some runs of a sweep failed; the others finished."""


@dataclass
class SweepResult:
    """What a call of :func:`run_sweep` did."""

    finished: dict[str, dict[str, Any]] = field(default_factory=dict)  # name -> summary
    skipped: list[str] = field(default_factory=list)  # finished before this call
    failed: dict[str, str] = field(default_factory=dict)  # name -> error


def _largest_node(ray) -> dict[str, float]:
    nodes = [n["Resources"] for n in ray.nodes() if n.get("Alive")]
    return {key: max((n.get(key, 0.0) for n in nodes), default=0.0) for key in ("CPU", "GPU")}


def _check_fits(runs: list[PlannedRun], ray) -> None:
    big = _largest_node(ray)
    for r in runs:
        if r.num_cpus > big["CPU"] or r.num_gpus > big["GPU"]:
            raise ConfigError(
                f"run {r.name} asks {r.num_cpus:g} CPU(s) and {r.num_gpus:g} GPU(s) (its torch "
                f"threads + --env-cpus, --gpus-per-run), but the largest node has "
                f"{big['CPU']:g} CPU(s) and {big['GPU']:g} GPU(s)"
            )


class _Lock:
    """An exclusive lock on the sweep directory, so that two drivers never share it."""

    def __init__(self, root: Path):
        root.mkdir(parents=True, exist_ok=True)
        self.path = root / ".lock"
        self.fh = open(self.path, "a")  # noqa: SIM115

    def __enter__(self) -> _Lock:
        try:
            fcntl.flock(self.fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self.fh.close()
            raise ConfigError(
                f"another `cospec sweep` is running on {self.path.parent}; wait for it or stop it"
            ) from None
        return self

    def __exit__(self, *exc: Any) -> None:
        fcntl.flock(self.fh, fcntl.LOCK_UN)
        self.fh.close()


def run_sweep(
    root: str | Path,
    runs: list[PlannedRun],
    *,
    address: str | None = None,
    num_cpus: int | None = None,
    max_retries: int = 3,
    progress: bool = True,
    refresh_s: float = 2.0,
    log: Callable[[str], None] = print,
) -> SweepResult:
    """Run every unfinished run of ``runs`` as a Ray task; finished ones are left alone."""
    import ray

    from cospec.sweep.task import execute_run

    sd = SweepDir(root)
    result = SweepResult()
    with _Lock(sd.root):
        todo = []
        for r in runs:
            if r.finished(sd.root):
                result.skipped.append(r.name)
            else:
                todo.append(r)
        if not todo:
            log(f"all {len(runs)} run(s) in {sd.root} are finished; nothing to do")
            return result
        connected = connect(address, num_cpus)
        try:
            _check_fits(todo, ray)
            total = ray.cluster_resources()
            log(
                f"Ray: {total.get('CPU', 0):g} CPU(s), {total.get('GPU', 0):g} GPU(s); "
                f"{len(todo)} run(s) to do, {len(result.skipped)} finished before"
            )
            remote = ray.remote(execute_run)
            session = uuid.uuid4().hex
            pending = {}
            for r in todo:
                ref = remote.options(
                    num_cpus=r.num_cpus,
                    num_gpus=r.num_gpus,
                    max_retries=max_retries,
                    retry_exceptions=False,
                    name=f"cospec-sweep:{r.name}",
                ).remote(str(sd.root.resolve()), r.name, r.settings.to_dict(), session)
                pending[ref] = r.name
            table = LiveTable(enabled=progress)
            states = {r.name: None for r in runs}
            for name in result.skipped:
                states[name] = "done"
            while pending:
                ready, _ = ray.wait(list(pending), num_returns=1, timeout=refresh_s)
                for ref in ready:
                    name = pending.pop(ref)
                    try:
                        result.finished[name] = ray.get(ref)
                        states[name] = "done"
                    except Exception as exc:  # the run's own error, or retries used up
                        result.failed[name] = _reason(exc)
                        states[name] = "failed"
                        log(f"run {name} failed: {result.failed[name]}")
                table.show([_row(sd, n, s, session) for n, s in states.items()])
        finally:
            if connected:
                ray.shutdown()  # a local Ray stops; a cluster is only left
    if result.failed:
        names = ", ".join(sorted(result.failed))
        raise SweepFailed(
            f"{len(result.failed)} run(s) failed ({names}); their logs are in {sd.root / 'logs'}. "
            f"Running the same `cospec sweep` again resumes them and redoes nothing finished"
        )
    return result


def _row(sd: SweepDir, name: str, state: str | None, session: str) -> dict[str, Any]:
    """A row; a run neither finished nor started by a worker of this session is queued."""
    if state is None:
        status = sd.read_status(name) or {}
        if status.get("session") != session or status.get("state") != "running":
            state = "queued"
    return run_row(sd, name, state)


def _reason(exc: BaseException) -> str:
    cause = getattr(exc, "cause", None)
    if cause is not None:
        return f"{type(cause).__name__}: {cause}"
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[-1] if text else ''}"


__all__ = ["SweepFailed", "SweepResult", "connect", "run_sweep"]
