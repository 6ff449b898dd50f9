from .matcher import SAM, default_conf, filter_matches

__all__ = ["SAM", "default_conf", "filter_matches"]
