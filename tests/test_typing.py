"""Structural typing, checked twice: mypy (this file is in its ``files``) and pytest.

mypy checks that the library's classes conform to the protocols of
:mod:`mtfactors.domain` (an assignment to a protocol-typed name fails the
type check when a member is missing or has another signature); the tests
check the same members at run time with the resolver's ``check_provides``.
"""

from __future__ import annotations

from mtfactors.domain import AgentModel, Domain, FittedModel, NoiseDrivenModel, Policy, QFunction, check_provides
from mtfactors.envs import BeadsOnAWire, LakeCrossing
from mtfactors.models import MTFactors, STFactors
from mtfactors.planning import FittedQ, GreedyQPolicy, LookaheadPolicy, RandomPolicy


def test_the_lake_conforms_to_the_domain_and_model_protocols() -> None:
    lake: Domain = LakeCrossing()
    simulator: NoiseDrivenModel = LakeCrossing()
    check_provides(lake, Domain, "domain")
    check_provides(simulator, NoiseDrivenModel, "model")


def test_the_beads_conform_to_the_domain_and_model_protocols() -> None:
    beads: Domain = BeadsOnAWire()
    simulator: NoiseDrivenModel = BeadsOnAWire()
    check_provides(beads, Domain, "domain")
    check_provides(simulator, NoiseDrivenModel, "model")


def test_the_learners_conform_to_the_fitted_model_protocol() -> None:
    models: list[FittedModel] = [STFactors(), MTFactors()]
    noise_driven: list[NoiseDrivenModel] = [STFactors(), MTFactors()]
    agent_models: list[AgentModel] = [STFactors(), MTFactors()]
    for fitted in models:
        check_provides(fitted, FittedModel, "model")
    for simulator in noise_driven:
        check_provides(simulator, NoiseDrivenModel, "model")
    for agent_model in agent_models:
        check_provides(agent_model, AgentModel, "agent_model")


def test_the_policies_conform_to_the_policy_protocol() -> None:
    q_function: QFunction = FittedQ()
    policies: list[Policy] = [RandomPolicy(), GreedyQPolicy(q_function), LookaheadPolicy(LakeCrossing(), q_function)]
    for policy in policies:
        check_provides(policy, Policy, "policy")
