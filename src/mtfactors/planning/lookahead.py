"""The paper's model-based lookahead policy (Sec. 5.2, step 3).

For every action ``a`` of the current state ``s``, simulate ``n_rollouts``
rollouts of ``depth`` steps with a transition model (all factors, so the
interactions with the objects are planned), add the known rewards (Sec. 3.1)
and end with the Q-function of the agent alone; the action with the highest
average wins:

    score(s, a) = 1/R sum_r [ sum_{t<T_r} gamma^t r_t
                              + [no terminal state reached] gamma^depth max_a' Q(x_{0,depth}, a') ]

Inside a rollout:

* step 0 takes the action being scored; every later step takes the greedy
  action of the Q-function on the agent factor of the simulated state,
  ``argmax_a' Q(x_{0,t}, a')`` (ties: the lowest index). The paper does not
  say how the later actions are chosen; greedy on the Q-function is the
  choice that makes the rollout an estimate of the value of following the
  Q-function's advice after the first step.
* a transition into a terminal state (``domain.terminal``: goal or shore)
  earns its reward once, discounted by ``gamma^t``; after it the rollout earns
  nothing and is not bootstrapped (the state is absorbing). The batch keeps
  simulating it, masked, so that the array stays rectangular.
* with ``type_sample`` models (MT-factors) every rollout draws one stored
  type sample ``k`` and keeps it for all its steps (end of Sec. 4.3).

Beyond the paper (off by default): an *exploration bonus* (Sec. 6.2: "an
exploration bonus for factor interactions whose parameters are not yet
accurately estimated; the fewer data points, the bigger the bonus"). With
``bonus`` set and ``bonus_beta > 0`` every simulated step earns, besides its
reward, ``bonus_beta * sum_f u_f(x_t, a_t)``, the model's
:meth:`~mtfactors.models.uncertainty.UncertaintyMixin.uncertainty` about the
rows of that step (every factor's row: every row of a real transition
becomes training data, the objects' interactions among themselves too),
discounted like the reward and only while the rollout is alive (the step into
a terminal state earns it, the leaf's ``max_a' Q`` does not). It changes the
scores, hence the chosen actions, and nothing else: the later actions of a
rollout stay greedy on ``Q`` and :func:`~mtfactors.planning.evaluate` reports
the true return. ``bonus=None`` or ``bonus_beta=0`` is the lookahead without
it, bit for bit.

Everything is one batch of shape ``(B, n_actions, n_rollouts, n_factors, D)``:
no Python loop over episodes, actions or rollouts; a loop over the ``depth``
steps only.

Randomness: ``act(states, rngs)`` takes one Generator per episode. Each
episode draws, from its own Generator, its rollouts' type samples (when the
model has more than one) and then the standard-normal noise of all its
rollout steps, shape ``(depth, n_actions, n_rollouts, n_factors, D)``. The
noise drives the model through ``model.transition_with_noise(states, actions,
noise, type_sample=...)`` when the model has it (the simulator and the
learned models do); then an episode's decisions depend
on its own stream only, and a batch of episodes decides exactly as the
episodes one by one. A model with only ``sample_next(states, actions, rng)``
gets one Generator seeded from one draw of every episode's Generator:
deterministic under a seed, but no longer independent of the batch.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from .._validation import check_bool, check_choice, check_float, check_int
from ..domain import UNCERTAINTY_KINDS, PlanningDomain, QFunction, TransitionModel, check_provides
from ..envs import domain_of, resolve_domain
from .policies import Rngs, check_q_function, check_state_batch, draw_actions, legal_mask, per_episode_rngs


@dataclass(frozen=True)
class LookaheadSettings:
    """The settings of a :class:`LookaheadPolicy` without its model and Q-function, checked when made.

    The one home of the lookahead's settings: :class:`LookaheadPolicy` checks
    its arguments by making one, and every caller that keeps settings apart
    from a model (an experiment's preset, the online agent, the command line)
    holds one and calls :meth:`build`. The fields are
    :class:`LookaheadPolicy`'s arguments of the same names.

    Raises
    ------
    ValueError, TypeError
        Naming the field, for a bad value.
    """

    depth: int = 5
    n_rollouts: int = 4
    common_random_numbers: bool = False
    noise_scale: float = 1.0
    bonus: str | None = None
    bonus_beta: float | None = None

    def __post_init__(self) -> None:
        set_ = functools.partial(object.__setattr__, self)
        set_("depth", check_int(self.depth, "depth", minimum=0))
        set_("n_rollouts", check_int(self.n_rollouts, "n_rollouts", minimum=1))
        set_("common_random_numbers", check_bool(self.common_random_numbers, "common_random_numbers"))
        set_("noise_scale", check_float(self.noise_scale, "noise_scale", minimum=0.0))
        check_choice(self.bonus, "bonus", (None, *UNCERTAINTY_KINDS))
        if self.bonus_beta is not None:
            set_("bonus_beta", check_float(self.bonus_beta, "bonus_beta", minimum=0.0))
            if self.bonus is None and self.bonus_beta != 0.0:
                raise ValueError(f"bonus_beta must be None or 0 without a bonus, got {self.bonus_beta:g} (it weighs "
                                 f"the exploration bonus: give bonus, one of {UNCERTAINTY_KINDS}, too)")

    def bonus_weight(self, domain: object) -> float:
        """The bonus's weight on ``domain``: ``bonus_beta`` when given, else the domain's for the form
        (``domain.bonus_weights[bonus]``); 0.0 without a bonus.

        Raises
        ------
        ValueError
            With a bonus, no ``bonus_beta`` and a domain that gives no weight for the form.
        """
        if self.bonus is None:
            return 0.0
        if self.bonus_beta is not None:
            return self.bonus_beta
        weights = getattr(domain, "bonus_weights", None)
        weight = weights.get(self.bonus) if isinstance(weights, Mapping) else None
        if weight is None:
            raise ValueError(f"bonus_beta must be given for bonus={self.bonus!r} (a float >= 0, in reward units per "
                             f"unit of uncertainty): {type(domain).__name__} gives no default weight (no "
                             f"bonus_weights[{self.bonus!r}])")
        return check_float(weight, f"{type(domain).__name__}.bonus_weights[{self.bonus!r}]", minimum=0.0)

    def resolved(self, domain: object) -> LookaheadSettings:
        """These settings with ``bonus_beta`` set to :meth:`bonus_weight` on ``domain`` (None without a bonus)."""
        return replace(self, bonus_beta=self.bonus_weight(domain) if self.bonus is not None else None)

    def without_bonus(self) -> LookaheadSettings:
        """These settings with no exploration bonus (how a policy is evaluated)."""
        return replace(self, bonus=None, bonus_beta=None)

    def build(self, model: TransitionModel, q_function: QFunction,
              domain: PlanningDomain | None = None) -> LookaheadPolicy:
        """The :class:`LookaheadPolicy` of these settings with ``model`` and ``q_function``."""
        return LookaheadPolicy(model, q_function, domain=domain, **asdict(self))

    def to_config(self) -> dict[str, Any]:
        """The settings as plain JSON (field -> value)."""
        return asdict(self)


class LookaheadPolicy:
    """Lookahead with a transition model, scored by a Q-function (Sec. 5.2).

    Parameters
    ----------
    model : TransitionModel
        ``sample_next(states, actions, rng, *, type_sample=None)`` and
        ``n_type_samples``: STFactors, MTFactors or the simulator itself (the
        paper's True-Model).
    q_function : FittedQ (fitted)
        ``q_values(agent_states) -> (..., n_actions)`` on the agent factor.
    depth : int, default 5
        Steps simulated per rollout (the paper: 5). 0 gives the greedy
        policy of the Q-function.
    n_rollouts : int, default 4
        Rollouts per action (the paper: 4).
    domain : PlanningDomain, optional
        Known reward, terminal states, gamma. By default the model's
        ``domain`` (a learned model), the model itself when it is a domain (a
        simulator: the True-Model), else the paper's lake.
    common_random_numbers : bool, default False
        Beyond the paper: rollout ``r`` of every action sees the same noise
        (and type sample), so the actions are compared on the same draws and
        the noise of the comparison cancels (a variance reduction). False is
        the paper: independent draws per action.
    noise_scale : float, default 1.0
        Beyond the paper: the model's noise is multiplied by this in the
        rollouts; 0 simulates the model's mean (deterministic rollouts
        but for the type samples). 1 is the paper.

    bonus : {None, "count", "variance"}, default None
        Beyond the paper: the exploration bonus of the rollouts (module
        docstring), the model's ``uncertainty(..., kind=bonus)`` summed over
        the factors of each simulated step. ``"count"``: ``1 / sqrt(n + 1)``
        per row, ``n`` the training rows of the model of its tuple (MT: of its
        type tuple ``c_h``); ``"variance"``: the ridge predictive variance
        ``phi^T (Phi^T Phi + lambda I)^{-1} phi`` (``docs/models.md``,
        "Uncertainty"). None is the paper: no bonus. Needs a model with
        ``uncertainty`` (:class:`mtfactors.domain.UncertainModel`: ST- and
        MT-factors; not the simulator), else ``ValueError``. A model read
        from a file has no Gram matrices (nor, MT, row counts): its
        ``uncertainty`` raises at the first :meth:`scores`.
    bonus_beta : float, optional
        The bonus's weight ``beta >= 0`` per unit of uncertainty, in reward
        units; 0 turns it off. None (the default) takes the domain's weight
        for the form, ``domain.bonus_weights[bonus]`` (its scale is the
        domain's rewards; the lake and the beads give one, see
        :attr:`~mtfactors.envs.LakeCrossing.bonus_weights`); a domain without
        one needs it given. Without a bonus it must be None or 0.
    rollout_policy : object with ``action_probabilities(states)``, optional
        Beyond the paper: the rollouts' later actions are drawn from this
        stochastic policy (probabilities of shape ``states.shape[:-2] +
        (n_actions,)``, e.g. :class:`~mtfactors.planning.RandomPolicy`, or an
        equilibrium strategy of a game) by the inverse CDF of uniform numbers
        each episode draws from its own Generator, instead of greedily on the
        Q-function. None is the paper (greedy on ``q_function``). With
        :class:`~mtfactors.planning.ZeroQ` as the Q-function, the rollouts
        estimate the value of the rollout policy after each first action (a
        rollout improvement of it), for episodes that end within the depth.
    hidden_posterior : object with ``sample(states, uniform)``, optional
        Needed for (and only for) a domain with ``hidden_entries`` (a poker
        opponent's card): every rollout starts from the state with the hidden
        entries drawn from the model's posterior given what the agent sees,
        and the type sample drawn jointly with them, so that the scores never
        depend on the hidden entries themselves
        (:class:`~mtfactors.planning.opponents.HiddenCardPosterior` of the
        same model).

    ``common_random_numbers`` and ``noise_scale`` need a model driven by
    pre-drawn noise (``transition_with_noise``, or the simulator). A domain
    with ``legal_actions(states)`` (:mod:`mtfactors.planning.policies`) has
    its illegal first actions scored ``-inf`` (never chosen), and the
    rollouts' greedy actions and leaf values range over the legal actions only.
    """

    def __init__(self, model: TransitionModel, q_function: QFunction, depth: int = 5, n_rollouts: int = 4,
                 domain: PlanningDomain | None = None, *, common_random_numbers: bool = False,
                 noise_scale: float = 1.0, bonus: str | None = None, bonus_beta: float | None = None,
                 rollout_policy: Any = None, hidden_posterior: Any = None) -> None:
        settings = LookaheadSettings(depth=depth, n_rollouts=n_rollouts, common_random_numbers=common_random_numbers,
                                     noise_scale=noise_scale, bonus=bonus, bonus_beta=bonus_beta)
        self.model = check_provides(model, TransitionModel, "model")
        self.q_function = check_q_function(q_function)
        self.domain = resolve_domain(domain if domain is not None else domain_of(model, PlanningDomain), PlanningDomain)
        self.depth = settings.depth
        self.n_rollouts = settings.n_rollouts
        self.common_random_numbers = settings.common_random_numbers
        self.noise_scale = settings.noise_scale
        self.bonus = settings.bonus
        self.bonus_beta = settings.bonus_weight(self.domain)
        if (self.common_random_numbers or self.noise_scale != 1.0) and _noise_transition(model) is None:
            raise ValueError(
                "common_random_numbers and noise_scale need a model with transition_with_noise(states, actions, "
                f"noise, type_sample=...) (mtfactors.domain.NoiseDrivenModel); {type(model).__name__} has none"
            )
        if rollout_policy is not None and not callable(getattr(rollout_policy, "action_probabilities", None)):
            raise TypeError("rollout_policy must provide action_probabilities(states) (e.g. a RandomPolicy), got "
                            f"{type(rollout_policy).__name__}")
        self.rollout_policy = rollout_policy
        self.hidden_posterior = _check_hidden_posterior(self.domain, hidden_posterior)
        if self._bonus_on and not callable(getattr(model, "uncertainty", None)):
            raise ValueError(
                f"bonus={bonus!r} needs a model with uncertainty(states, actions, kind=..., type_sample=...) "
                f"(mtfactors.domain.UncertainModel: STFactors, MTFactors); {type(model).__name__} has none"
            )

    @property
    def _bonus_on(self) -> bool:
        return self.bonus is not None and self.bonus_beta > 0

    def __repr__(self) -> str:
        extra = "".join([", common_random_numbers=True" if self.common_random_numbers else "",
                         f", noise_scale={self.noise_scale:g}" if self.noise_scale != 1.0 else "",
                         f", bonus={self.bonus!r}, bonus_beta={self.bonus_beta:g}" if self._bonus_on else ""])
        return (f"LookaheadPolicy(model={type(self.model).__name__}, depth={self.depth}, "
                f"n_rollouts={self.n_rollouts}{extra})")

    def scores(self, states: ArrayLike, rngs: Rngs) -> np.ndarray:
        """The average rollout return of every action.

        Parameters
        ----------
        states : array of shape (B, n_factors, D)
        rngs : numpy.random.Generator or sequence of B Generators

        Returns
        -------
        ndarray of shape (B, n_actions)
        """
        domain = self.domain
        states = check_state_batch(states, domain)
        batch = states.shape[0]
        generators = per_episode_rngs(rngs, batch)
        n_actions, n_rollouts, depth = domain.n_actions, self.n_rollouts, self.depth
        shape = (batch, n_actions, n_rollouts)
        first = np.broadcast_to(np.arange(n_actions)[None, :, None], shape)
        legal = legal_mask(domain, states)
        if depth == 0:
            q = self.q_function.q_values(states[:, 0, :])
            return q if legal is None else np.where(legal, q, -np.inf)
        n_types = int(getattr(self.model, "n_type_samples", 1))
        transition = _noise_transition(self.model)
        type_sample, noise, batch_rng = self._draw(generators, batch, n_types, transition is not None)
        uniform = self._draw_uniforms(generators, batch) if self.rollout_policy is not None else None

        if self.hidden_posterior is None:
            current = np.broadcast_to(states[:, None, None], shape + states.shape[1:])
        else:  # every rollout draws what the agent cannot see (and the type sample with it) from the posterior
            hidden_uniform = self._draw_uniforms(generators, batch, per_step=False)
            current, drawn = self.hidden_posterior.sample(states, hidden_uniform)
            type_sample = drawn if drawn is not None else type_sample
        actions = first
        total = np.zeros(shape)
        alive = np.ones(shape, dtype=bool)
        discount = 1.0
        bonus_on = self._bonus_on
        for t in range(depth):
            if bonus_on:  # the rows of this step's transition (current, actions)
                if t == 0 and type_sample is None and self.hidden_posterior is None:  # rollouts start alike
                    uncertainty = self.model.uncertainty(current[:, :, :1], actions[:, :, :1], kind=self.bonus)
                else:
                    uncertainty = self.model.uncertainty(current, actions, kind=self.bonus, type_sample=type_sample)
                bonus = self.bonus_beta * np.asarray(uncertainty, dtype=float).sum(axis=-1)
            if transition is not None:
                following = transition(current, actions, np.ascontiguousarray(noise[:, t]), type_sample=type_sample)
            else:
                following = self.model.sample_next(current, actions, batch_rng, type_sample=type_sample)
            following = np.asarray(following, dtype=float)
            reward = np.asarray(domain.reward(current, actions, following), dtype=float)
            if bonus_on:
                reward = reward + bonus
            total += np.where(alive, discount * reward, 0.0)
            alive &= ~np.asarray(domain.terminal(following), dtype=bool)
            discount *= domain.gamma
            q = self.q_function.q_values(following[..., 0, :])  # (B, A, R, n_actions)
            allowed = legal_mask(domain, following, require_one=False)
            if allowed is not None:  # the legal actions of each state (a state without any: all, it has ended)
                q = np.where(allowed | ~allowed.any(axis=-1, keepdims=True), q, -np.inf)
            if t + 1 < depth:
                if uniform is None:
                    actions = q.argmax(axis=-1)
                else:
                    probabilities = np.asarray(self.rollout_policy.action_probabilities(following), dtype=float)
                    actions = draw_actions(probabilities, uniform[:, t])
            current = following
        total += np.where(alive, discount * q.max(axis=-1), 0.0)
        scores = total.sum(axis=-1) / n_rollouts
        return scores if legal is None else np.where(legal, scores, -np.inf)

    def act(self, states: ArrayLike, rngs: Rngs) -> np.ndarray:
        """The action with the highest average rollout return (ties: the
        lowest index): int array of shape (B,). A state with one legal action
        (``legal_actions``: a game, the opponent to act) takes it without
        rollouts and draws no random numbers."""
        states = check_state_batch(states, self.domain)
        legal = legal_mask(self.domain, states)
        if legal is None:
            return self.scores(states, rngs).argmax(axis=-1).astype(np.int64)
        out = legal.argmax(axis=-1).astype(np.int64)
        choose = np.flatnonzero(legal.sum(axis=-1) > 1)
        if choose.size:
            generators = per_episode_rngs(rngs, states.shape[0])
            streams = generators if isinstance(generators, np.random.Generator) else [generators[i] for i in choose]
            out[choose] = self.scores(states[choose], streams).argmax(axis=-1)
        return out

    def _draw(self, generators, batch, n_types, with_noise):
        """Type samples (B, A, R) or None, noise (B, depth, A, R, F, D) or None,
        and the batch Generator for models without a noise interface.

        With common random numbers each episode draws one set for all actions
        (shape 1 on the action axis) and it is broadcast over the actions.
        """
        domain = self.domain
        n_actions = domain.n_actions
        drawn_actions = 1 if self.common_random_numbers else n_actions
        per_rollout = (drawn_actions, self.n_rollouts)
        noise_shape = (self.depth,) + per_rollout + (domain.n_factors, domain.factor_dim)
        if isinstance(generators, np.random.Generator):
            type_sample = generators.integers(0, n_types, size=(batch,) + per_rollout) if n_types > 1 else None
            noise = generators.standard_normal((batch,) + noise_shape) if with_noise else None
            batch_rng = generators
        else:
            type_sample = (np.stack([rng.integers(0, n_types, size=per_rollout) for rng in generators])
                           if n_types > 1 else None)
            noise = np.stack([rng.standard_normal(noise_shape) for rng in generators]) if with_noise else None
            batch_rng = None
            if not with_noise:
                batch_rng = np.random.default_rng([int(rng.integers(2**63 - 1)) for rng in generators])
        if self.common_random_numbers:
            if type_sample is not None:
                type_sample = np.broadcast_to(type_sample, (batch, n_actions, self.n_rollouts))
            noise = np.broadcast_to(noise, (batch, self.depth, n_actions) + noise.shape[3:])
        if noise is not None and self.noise_scale != 1.0:
            noise = noise * self.noise_scale
        return type_sample, noise, batch_rng


    def _draw_uniforms(self, generators, batch, per_step=True):
        """Uniform numbers (B, depth, A, R) (the rollout policy's) or, ``per_step=False``, (B, A, R) (the hidden
        entries' draws), each episode's from its own Generator (after its noise), shared by the actions with
        common random numbers."""
        drawn_actions = 1 if self.common_random_numbers else self.domain.n_actions
        steps = (self.depth,) if per_step else ()
        shape = steps + (drawn_actions, self.n_rollouts)
        if isinstance(generators, np.random.Generator):
            uniform = generators.random((batch,) + shape)
        else:
            uniform = np.stack([rng.random(shape) for rng in generators])
        return np.broadcast_to(uniform, (batch,) + steps + (self.domain.n_actions, self.n_rollouts))


def _check_hidden_posterior(domain, hidden_posterior):
    """``hidden_posterior`` checked against the domain: needed (with ``sample``) where the domain declares
    ``hidden_entries``, else the rollouts would read what the agent cannot see; refused where it hides nothing."""
    hides = bool(tuple(getattr(domain, "hidden_entries", ()) or ()))
    if hidden_posterior is None:
        if hides:
            raise ValueError(f"{type(domain).__name__} declares hidden_entries: give hidden_posterior= (for a poker "
                             "population mtfactors.planning.opponents.HiddenCardPosterior(domain, model)), else "
                             "the lookahead's rollouts would read what the agent cannot see")
        return None
    if not hides:
        raise ValueError(f"hidden_posterior is for a domain with hidden_entries; {type(domain).__name__} has none")
    if not callable(getattr(hidden_posterior, "sample", None)):
        raise TypeError("hidden_posterior must provide sample(states, uniform) -> (states, type_sample), got "
                        f"{type(hidden_posterior).__name__}")
    return hidden_posterior


def _noise_transition(model):
    """``model.transition_with_noise(states, actions, noise, type_sample=...)``
    (pre-drawn standard-normal noise of the states' shape), or None."""
    method = getattr(model, "transition_with_noise", None)
    return method if callable(method) else None
