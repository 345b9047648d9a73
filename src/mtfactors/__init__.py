"""mtfactors: multi-task learning of factored-state transition models.

An implementation of Simm, Hachiya and Sugiyama (2012), "Multi-Task Approach
to Reinforcement Learning for Factored-State Markov Decision Problems".
"""

from .data import Transitions, collect_episodes, collect_simulated, collect_uniform
from .envs import LakeCrossing, LakeParams

__version__ = "0.1.0"

__all__ = [
    "LakeCrossing",
    "LakeParams",
    "Transitions",
    "collect_episodes",
    "collect_simulated",
    "collect_uniform",
]
