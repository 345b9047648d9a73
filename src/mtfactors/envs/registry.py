"""The domains the package knows by name, and the one resolver every entry point uses.

:func:`resolve_domain` is the single place that turns a ``domain`` argument
into a domain: None gives the paper's lake, anything else must provide the
members of the protocol asked for (:mod:`mtfactors.domain`), or a
``TypeError`` names what is missing. :func:`domain_from_config` rebuilds a
known domain (:data:`KNOWN_DOMAINS`) from the config stored in data, model
and run files.
"""

from __future__ import annotations

from typing import Any

from ..domain import FactoredDomain, check_provides, protocol_members
from .beads import BeadsOnAWire
from .herding import Herding
from .highway import HighwayTraffic
from .lake import LakeCrossing
from .poker import KuhnPopulation, PopulationPoker

__all__ = ["KNOWN_DOMAINS", "domain_from_config", "domain_of", "resolve_domain"]


def resolve_domain(domain: Any, protocol: type = FactoredDomain, *, name: str = "domain") -> Any:
    """The domain of an entry point: the paper's lake when ``domain`` is None, else ``domain`` checked.

    Parameters
    ----------
    domain : object or None
        A user's domain, or None for ``LakeCrossing()`` (the paper's lake).
    protocol : type, default FactoredDomain
        The part of :class:`Domain` the caller uses.
    name : str, default "domain"
        The argument's name, for the error message.

    Returns
    -------
    object
        A new ``LakeCrossing()`` when ``domain`` is None, else ``domain``.

    Raises
    ------
    TypeError
        If ``domain`` lacks a member of ``protocol``.
    """
    if domain is None:
        return LakeCrossing()
    return check_provides(domain, protocol, name)


def domain_of(model: Any, protocol: type) -> Any:
    """The domain a model belongs to, for an entry point given no ``domain``: the model's ``domain``
    attribute when set (a learned model), the model itself when it provides ``protocol`` (a simulator
    used as the True-Model), else None (:func:`resolve_domain` then gives the paper's lake)."""
    domain = getattr(model, "domain", None)
    if domain is not None:
        return domain
    if all(hasattr(model, member) for member in protocol_members(protocol)):
        return model
    return None


def domain_from_config(config: Any, *, source: str = "config") -> Any:
    """Rebuild a domain from the ``to_config()`` stored with data, models and runs.

    Parameters
    ----------
    config : dict
        A domain's ``to_config()``: ``{"domain": name, ...}`` with a name of
        :data:`KNOWN_DOMAINS` (the lake, the beads of ``docs/own-domain.md``, the herding task).
    source : str
        Where the config comes from (a file's path), for the error message.

    Raises
    ------
    ValueError
        If ``config`` names no known domain or its parameters are invalid.
    """
    kind = config.get("domain") if isinstance(config, dict) else type(config).__name__
    if not isinstance(config, dict) or kind not in KNOWN_DOMAINS:
        raise ValueError(f"{source}: a domain config of {sorted(KNOWN_DOMAINS)} can be rebuilt by name, got domain "
                         f"{kind!r}; pass the domain object (domain=...) instead")
    try:
        return KNOWN_DOMAINS[kind].from_config(config)
    except (TypeError, ValueError, KeyError) as error:
        raise ValueError(f"{source}: invalid {kind} config: {error}") from error


#: The domains whose ``to_config()`` :func:`domain_from_config` rebuilds, by their config's ``"domain"`` name.
KNOWN_DOMAINS: dict[str, Any] = {"lake": LakeCrossing, "beads": BeadsOnAWire, "herding": Herding,
                                  "poker": PopulationPoker, "kuhn": KuhnPopulation, "highway": HighwayTraffic}
