"""Environments: the lake crossing task (batched simulator and Gymnasium env), the beads and herding tasks, poker,
motorway traffic from highway-env (an optional extra).

Also the registry of the domains known by name and the resolver of every
entry point's ``domain`` argument (:mod:`mtfactors.envs.registry`).

Importing this package registers ``mtfactors/LakeCrossing-v0`` with Gymnasium
(``gymnasium.make`` and ``gymnasium.make_vec(...,
vectorization_mode="vector_entry_point")``).
"""

from gymnasium.envs.registration import register
from gymnasium.envs.registration import registry as gymnasium_registry

from .beads import BeadsOnAWire
from .herding import Herding
from .highway import HighwayTraffic
from .lake import LakeCrossing, LakeParams
from .poker import PopulationPoker
from .registry import KNOWN_DOMAINS, domain_from_config, domain_of, resolve_domain

ENV_ID = "mtfactors/LakeCrossing-v0"

if ENV_ID not in gymnasium_registry:
    register(
        id=ENV_ID,
        entry_point="mtfactors.envs.gym_env:LakeCrossingEnv",
        vector_entry_point="mtfactors.envs.gym_env:LakeCrossingVectorEnv",
    )

__all__ = ["ENV_ID", "KNOWN_DOMAINS", "BeadsOnAWire", "Herding", "HighwayTraffic", "LakeCrossing", "LakeParams",
           "PopulationPoker", "domain_from_config", "domain_of", "resolve_domain"]
