"""The paper's experiment, end to end (Sec. 5.4): ``mtfactors reproduce``."""

from .reproduce import PRESETS, load_preset, make_jobs, reproduce, resolve_config

__all__ = ["PRESETS", "load_preset", "make_jobs", "reproduce", "resolve_config"]
