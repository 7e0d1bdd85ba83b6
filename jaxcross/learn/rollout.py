"""The one greedy episode step that every rollout of a trained car shares: the evaluation and
best-weights selection (``jaxcross.learn.evaluate``), the cross-evaluation
(``jaxcross.learn.crosseval``, through the evaluation) and the simulated sessions
(``experiment.batch``), with or without the safety shield (``greedy_choice``). Each adds its
own record of a step (accumulators, or a trajectory) on top, so what the car does and when an
episode ends are defined once.

An episode's carry is ``Play``; ``play_step`` moves it one env step and holds the state of an
episode that has ended, so a batch of episodes can run in lockstep under ``vmap``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxcross.core import dynamics
from jaxcross.core.env import advance, observe
from jaxcross.core.shield import ESCAPE_HORIZON, shield_mask
from jaxcross.core.types import EnvParams, EnvState, Observation
from jaxcross.learn import dqn
from jaxcross.zoo.policy import mlp_q


class Play(NamedTuple):
    """The carry of one episode."""

    t: jax.Array  # int32: steps played
    state: EnvState
    obs: Observation
    done: jax.Array  # bool: the episode has ended (the state is then held)


class Step(NamedTuple):
    """What one ``play_step`` did, for the caller's own record of the episode."""

    live: jax.Array  # bool: the episode was still running, so this step counts
    before: EnvState  # the state the step started from
    walked: dynamics.PedMove  # where the pedestrian moved to
    after: Play  # the carry after the step (held where ``live`` is False)
    reward: jax.Array
    info: dict  # the env's step info (the action taken, goal, collision, the reward terms, ...)


def start(state: EnvState) -> Play:
    """The carry at an episode's first state."""
    return Play(jnp.zeros((), jnp.int32), state, observe(state), jnp.array(False))


def greedy_choice(layers, shift, scale, obs: Observation, shield: bool = False,
                  horizon: int = ESCAPE_HORIZON):
    """The model's greedy action among the valid ones, and whether the shield changed it:
    with ``shield`` (static) the choice is among the actions ``jaxcross.core.shield`` keeps
    (its escapes looking ``horizon`` steps ahead), so it is the unshielded choice wherever that
    one is kept (ties go to the lowest id in both)."""
    q = mlp_q(layers, shift, scale, obs.features)
    own = dqn.masked_argmax(q, obs.action_mask)
    if not shield:
        return own, jnp.array(False)
    action = dqn.masked_argmax(q, shield_mask(obs.features, obs.action_mask, horizon))
    return action, action != own


def play_step(play: Play, action, draws, params: EnvParams, stop=False) -> Step:
    """One env step of ``action`` with the pedestrian's uniform ``draws``. An episode that had
    ended, or that ``stop`` ends before this step (a recorded drive that ran out), is held."""
    stop = jnp.asarray(stop, bool)  # ~False would be the int −1
    draws = jnp.asarray(draws, play.state.ped.dtype)
    walked = dynamics.pedestrian_step(play.state, draws, params)
    obs2, state2, reward, term, trunc, info = advance(play.state, action, walked, params)
    live = ~play.done & ~stop
    keep = lambda new, old: jax.tree.map(lambda a, b: jnp.where(live, a, b), new, old)  # noqa: E731
    after = Play(play.t + 1, keep(state2, play.state), keep(obs2, play.obs),
                 play.done | stop | (live & (term | trunc)))
    return Step(live, play.state, walked, after, reward, info)
