from .matcher import SAM, default_conf, filter_matches
from .pretrained import load_sam

__all__ = ["SAM", "default_conf", "filter_matches", "load_sam"]
