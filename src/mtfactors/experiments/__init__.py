"""The paper's experiment, end to end (Sec. 5.4): ``mtfactors reproduce``."""

from .config import PRESETS, load_preset, resolve_config
from .grid import make_jobs
from .reproduce import reproduce

__all__ = ["PRESETS", "load_preset", "make_jobs", "reproduce", "resolve_config"]
