"""Reading a saved ST- or MT-factors model back (the writer is ``FactoredModel.save``)."""

from __future__ import annotations

import json
from typing import Any

import numpy as np

from .._io import load_npz
from .._validation import StrPath
from ..domain import FactoredDomain
from ..envs import domain_from_config
from .files import MODEL_FORMAT, MODEL_VERSION
from .mt_factors import MTFactors
from .st_factors import STFactors

__all__ = ["load_model"]


def load_model(path: StrPath, domain: FactoredDomain | None = None) -> STFactors | MTFactors:
    """Load a model written by ``save``.

    Parameters
    ----------
    path : str or path
    domain : optional
        The domain to attach; rebuilt from the file's config when omitted (a
        domain of :data:`mtfactors.domain.KNOWN_DOMAINS`); when given, its
        ``to_config()`` must equal the file's.

    Returns
    -------
    STFactors or MTFactors

    Raises
    ------
    ValueError
        For a missing, corrupt, foreign or inconsistent file.
    """
    meta, arrays = load_npz(path, MODEL_FORMAT, MODEL_VERSION)
    kinds: dict[str, type[STFactors] | type[MTFactors]] = {"st": STFactors, "mt": MTFactors}
    if meta.get("kind") not in kinds:
        raise ValueError(f"{path}: unknown model kind {meta.get('kind')!r}")
    stored = meta.get("domain")
    if domain is None:
        domain = domain_from_config(stored, source=str(path))
    elif isinstance(stored, dict) and callable(getattr(domain, "to_config", None)) and _as_json(domain) != stored:
        given = _as_json(domain)
        if stored.get("domain") != given.get("domain"):
            raise ValueError(f"{path}: the model was fitted on domain {stored.get('domain')!r}, not on the "
                             f"{given.get('domain')!r} given; pass the domain it was fitted on")
        differ = sorted(key for key in set(stored) | set(given) if stored.get(key) != given.get(key))
        raise ValueError(f"{path}: the model was fitted on another domain than the one given (they differ in "
                         f"{', '.join(differ)}); pass the domain it was fitted on")
    hyper = meta.get("hyperparameters")
    if not isinstance(hyper, dict):
        raise ValueError(f"{path}: missing hyperparameters")
    try:
        model = kinds[meta["kind"]](domain, **hyper)
        model.restore(arrays, meta)
    except (KeyError, TypeError, ValueError, np.linalg.LinAlgError) as error:
        raise ValueError(f"{path}: corrupt or inconsistent model file ({type(error).__name__}: {error})") from error
    return model


def _as_json(domain: Any) -> Any:
    """A domain's config as it reads back from a file (tuples become lists)."""
    return json.loads(json.dumps(domain.to_config()))
