"""Ray, the one way cospec spreads work over processes or machines: joining or starting a cluster.

Used by the sweep (one task per run) and by a run's baselines trained side by side.
"""

from __future__ import annotations

import logging
import os

from cospec.errors import ConfigError


def connect(address: str | None, num_cpus: int | None = None) -> bool:
    """Join the Ray cluster at ``address`` ("auto": the one started on this machine with
    ``ray start``), or start a local one with ``num_cpus`` (default: this machine's cores).
    Returns False when Ray was already initialised by the caller (then it is used as it is)."""
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    import ray

    common = {"include_dashboard": False, "log_to_driver": False, "logging_level": "warning"}
    if ray.is_initialized():
        return False
    if address:
        if num_cpus is not None:
            raise ConfigError("--num-cpus sizes a local Ray; with --address the cluster is sized")
        try:
            ray.init(address=address, **common)
        except ConnectionError as exc:
            raise ConfigError(f"--address {address}: no Ray cluster there ({exc})") from None
    else:
        # a new local cluster gets token authentication by default, and Ray says so on every
        # start; keep the default (a token), drop the notice
        logging.getLogger("ray._private.authentication.authentication_token_setup").setLevel(
            logging.ERROR
        )
        ray.init(address="local", num_cpus=num_cpus or os.cpu_count() or 1, **common)
    return True
