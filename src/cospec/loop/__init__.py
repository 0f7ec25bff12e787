"""Algorithm 1 (concurrent learning of policy and specification) and its baselines."""

from cospec.loop.algorithm import Run, run
from cospec.loop.rundir import RunDir
from cospec.loop.settings import PRESETS, LoopSettings, settings_for

__all__ = ["LoopSettings", "PRESETS", "Run", "RunDir", "run", "settings_for"]
