"""radar-mjx: closed-loop robot-manipulation data factory (RADAR) on batched MuJoCo worlds."""

__version__ = "0.1.0"
