"""The lower level: TD3 and TD3-Lagrangian whose per-step cost is an STL formula's violation."""

# Optimisers import torch._dynamo, which loads triton's LLVM; once MuJoCo has loaded Mesa's EGL
# (MUJOCO_GL=egl) that import segfaults. Loading it first avoids the clash.
import torch._dynamo  # noqa: F401, I001

from cospec.rl.config import TD3Config, preset
from cospec.rl.evaluate import EvalResult
from cospec.rl.td3 import Agent, TrainingDivergedError
from cospec.rl.train import train

__all__ = ["TD3Config", "preset", "train", "Agent", "EvalResult", "TrainingDivergedError"]
