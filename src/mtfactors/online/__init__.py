"""The online agent (beyond the paper): it gathers its own data, round after round, and plans on what it learnt.

* :mod:`~mtfactors.online.agent`: :class:`OnlineAgent` (the loop) and :func:`learn`;
* :mod:`~mtfactors.online.store`: the resumable run directory (:func:`load_run` reads one);
* :mod:`~mtfactors.online.report`: its ``curve.csv``, ``curve.png`` and ``report.md``, and
  :func:`plot_learning_curves` of several runs.

``mtfactors learn`` runs it from the command line (``docs/online.md``).
"""

from .agent import OnlineAgent, learn, round_seed
from .report import plot_learning_curves
from .store import CURVE_COLUMNS, load_run

__all__ = ["CURVE_COLUMNS", "OnlineAgent", "learn", "load_run", "plot_learning_curves", "round_seed"]
