"""One run of a sweep, as the body of a Ray task: a new run, or the resume of an unfinished one.

The task only ever works on its own run directory, and every step of a run leaves its result
there before the next begins, so a retry after a dead worker (or a later sweep) continues from
the last completed step and the last training checkpoint.
"""

from __future__ import annotations

import os
import socket
import time
from pathlib import Path
from typing import Any

from cospec.sweep.layout import SweepDir


def execute_run(root: str, name: str, settings: dict[str, Any], session: str) -> dict[str, Any]:
    """Run (or resume) the sweep's run ``name``; returns its summary."""
    from cospec.loop import LoopSettings, run
    from cospec.loop.rundir import RunDir

    sd = SweepDir(root)
    before = sd.read_status(name) or {}
    same = before.get("session") == session
    status = {
        "session": session,
        "attempt": before.get("attempt", 0) + 1 if same else 1,
        "first_started": before.get("first_started") if same else time.time(),
        "started": time.time(),
        "host": socket.gethostname(),
        "node": _node_ip(),
        "pid": os.getpid(),
        "state": "running",
    }
    sd.write_status(name, status)
    log_path = sd.log(name)
    log_path.parent.mkdir(parents=True, exist_ok=True)
    with open(log_path, "a", buffering=1) as log_file:

        def log(message: str) -> None:
            log_file.write(f"{time.strftime('%H:%M:%S')} {message}\n")

        log(f"attempt {status['attempt']} on {status['host']} (pid {status['pid']})")
        run_dir = Path(root) / name
        resume = RunDir(run_dir).settings.exists()
        try:
            summary = run(
                LoopSettings.from_dict(settings), run_dir, resume=resume, progress=False, log=log
            )
        except BaseException as exc:
            log(f"failed: {type(exc).__name__}: {exc}")
            sd.write_status(name, {**status, "state": "failed", "error": str(exc)})
            raise
        log("finished")
    sd.write_status(name, {**status, "state": "done", "finished": time.time()})
    return summary


def _node_ip() -> str | None:
    try:
        import ray

        return ray.util.get_node_ip_address()
    except Exception:  # outside Ray (a test calling the function directly)
        return None
