"""cospec: learn a safe RL policy and the parameters of its pSTL safety specification together."""

__version__ = "0.1.0"
