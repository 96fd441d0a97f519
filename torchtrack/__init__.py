"""torchtrack: 3-D person tracking in stereo video by integrating optical flow and depth.

An implementation of Okada, Shirai, Miura & Kuno (2001) as a batched PyTorch
pipeline: images -> matching -> EKF predict -> prior and predicted observations
-> posterior and region -> shape features -> EKF update -> candidates.
"""
from torchtrack.config import Config, ConfigError, load_config

__version__ = "0.1.0"

__all__ = ["Config", "ConfigError", "load_config", "__version__"]
