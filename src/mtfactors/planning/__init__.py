"""Planning and evaluation (Sec. 5.2-5.4): Fitted-Q on the agent alone, the
lookahead policy, the baselines, and running policies on the lake."""

from .evaluate import evaluate, summary
from .fqi import BACKENDS, DEFAULT_LEAF_GRID, FittedQ, agent_alone_transitions
from .lookahead import LookaheadPolicy, LookaheadSettings
from .methods import POLICIES, make_policy
from .policies import GreedyQPolicy, RandomPolicy, ZeroQ

__all__ = [
    "BACKENDS",
    "DEFAULT_LEAF_GRID",
    "FittedQ",
    "GreedyQPolicy",
    "LookaheadPolicy",
    "LookaheadSettings",
    "POLICIES",
    "RandomPolicy",
    "ZeroQ",
    "agent_alone_transitions",
    "evaluate",
    "make_policy",
    "summary",
]
