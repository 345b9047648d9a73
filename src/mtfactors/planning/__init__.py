"""Planning and evaluation (Sec. 5.2-5.4): Fitted-Q on the agent alone, the
lookahead policy, the baselines, and running policies on the lake."""

from .evaluate import evaluate, summary
from .fqi import FittedQ, agent_alone_transitions
from .lookahead import LookaheadPolicy
from .policies import GreedyQPolicy, RandomPolicy

__all__ = [
    "FittedQ",
    "GreedyQPolicy",
    "LookaheadPolicy",
    "RandomPolicy",
    "agent_alone_transitions",
    "evaluate",
    "summary",
]
