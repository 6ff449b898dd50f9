"""SAM: Scene-Aware Feature Matching."""
from .model import SAM, default_conf

__version__ = "0.1.0"
__all__ = ["SAM", "default_conf", "__version__"]
