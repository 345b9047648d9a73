"""Environments: the lake crossing task (batched simulator and Gymnasium env) and the small beads-on-a-wire task.

Importing this package registers ``mtfactors/LakeCrossing-v0`` with Gymnasium
(``gymnasium.make`` and ``gymnasium.make_vec(...,
vectorization_mode="vector_entry_point")``).
"""

from gymnasium.envs.registration import register, registry

from .beads import BeadsOnAWire
from .lake import LakeCrossing, LakeParams

ENV_ID = "mtfactors/LakeCrossing-v0"

if ENV_ID not in registry:
    register(
        id=ENV_ID,
        entry_point="mtfactors.envs.gym_env:LakeCrossingEnv",
        vector_entry_point="mtfactors.envs.gym_env:LakeCrossingVectorEnv",
    )

__all__ = ["ENV_ID", "BeadsOnAWire", "LakeCrossing", "LakeParams"]
