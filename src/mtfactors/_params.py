"""Constructor parameters as scikit-learn's estimators have them: ``get_params``, ``set_params``, ``clone``.

An estimator's ``__init__`` only stores its arguments under their own names;
:class:`Parameters` reads them back from the signature. :func:`clone` makes an
unfitted copy from those arguments with some replaced: how a template
(``OnlineAgent(model=MTFactors(...), q_function=FittedQ(...))``) becomes the
estimator of one round. Unlike :func:`sklearn.base.clone` it does not deep-copy
the arguments: a domain is shared, not copied (the arguments are never
changed in place).
"""

from __future__ import annotations

import inspect
from typing import Any, TypeVar

_E = TypeVar("_E", bound="Parameters")


class Parameters:
    """``get_params`` / ``set_params`` from the constructor's signature (scikit-learn's convention)."""

    @classmethod
    def _parameter_names(cls) -> list[str]:
        return [name for name in inspect.signature(cls.__init__).parameters if name != "self"]

    def get_params(self, deep: bool = False) -> dict[str, Any]:
        """The constructor arguments, by name (``deep`` is accepted for scikit-learn's sake and ignored)."""
        return {name: getattr(self, name) for name in self._parameter_names()}

    def set_params(self: _E, **params: Any) -> _E:
        """Set constructor arguments; returns self.

        Raises
        ------
        ValueError
            For a name that is not a constructor argument.
        """
        names = self._parameter_names()
        for name, value in params.items():
            if name not in names:
                raise ValueError(f"{name!r} is not a parameter of {type(self).__name__} (one of {names})")
            setattr(self, name, value)
        return self

    def __repr__(self) -> str:
        shown = ", ".join(f"{k}={v!r}" for k, v in self.get_params().items() if k != "domain")
        return f"{type(self).__name__}({shown})"


def clone(estimator: _E, **params: Any) -> _E:
    """A new, unfitted estimator of ``estimator``'s class and arguments, ``params`` replacing some.

    Raises
    ------
    TypeError
        When ``estimator`` has no ``get_params``.
    ValueError
        For a name in ``params`` that is not a constructor argument.
    """
    if not callable(getattr(estimator, "get_params", None)):
        raise TypeError(f"expected an estimator with get_params(), got {type(estimator).__name__}")
    new = type(estimator)(**estimator.get_params())
    return new.set_params(**params)
