"""Gymnasium face of the crossing world: ``jaxcross/Crossing-v0``, single and vectorised.

Registration happens when this module is imported (``register_envs`` is idempotent)::

    import gymnasium as gym
    import jaxcross.gym  # noqa: F401  (registers jaxcross/Crossing-v0)
    env = gym.make("jaxcross/Crossing-v0", preset="paper", theta=(0, 0, 0), reward="shaped")
    envs = gym.make_vec("jaxcross/Crossing-v0", num_envs=1024)  # one jitted call per step

or, with nothing imported but gymnasium, through the module-qualified id
``gym.make("jaxcross.gym:jaxcross/Crossing-v0", ...)``. (Gymnasium 1.x no longer loads
``gymnasium.envs`` entry-point plugins, so a plain ``import gymnasium`` cannot register it.)
``import jaxcross`` itself stays cheap: it imports neither gymnasium nor this module.

Spaces (one env):
  * observation: ``Box(14,)`` float32 — ``[car left, top, 60, 30, 0, 0, 0, 0, ped left, top, 16,
    25, goal x, goal y]`` in raw pixels (see ``jaxcross.core.types``); bounds in
    ``observation_bounds``. With ``scaled=True`` (``gym.make(..., scaled=True)``, also for
    ``make_vec``) the same 14 numbers through the zoo's DQN input normalisation
    (``scale_observation``: ``(x - jaxcross.learn.dqn.INPUT_SHIFT) * INPUT_SCALE``, positions
    in about [-1, 1], constant slots 0), bounds ``scaled_observation_bounds``: what a learner
    without its own normalisation (MaskablePPO's MLP) wants. ``final_obs`` is scaled alike.
    ``observation=zoo.observation`` (``jaxcross.zoo.Zoo.observation``, e.g. ``{"observe_motion":
    True, "observe_car_motion": True}``) fills the unused slot as that zoo's networks expect;
    the default is the published layout (zeros).
  * action: ``Discrete(25)`` — ``a < 24`` moves in direction ``a % 8`` at ``a // 8 + 1`` px,
    24 is the no-op.

Action masks: ``info["action_mask"]`` int8[25] (feed it to ``env.action_space.sample(mask=...)``)
and ``env.action_masks()`` bool[25] (what sb3-contrib's ``MaskablePPO`` calls). A masked-out
action is the core's documented no-op: the car stays put, as if 24 had been taken, and
``info["valid_action"]`` is False. With ``shield=True`` (``gym.make(..., shield=True)``, also
for ``make_vec``) both masks are narrowed by the safety shield (``jaxcross.core.shield``): the
valid actions after which the car can still escape a pedestrian moving at most 2 px per axis
(else those it cannot overlap on the same step; all valid actions where none is clear). The
shield masks and does not enforce:
a learner that samples from the mask (MaskablePPO) never takes a blocked action, but the env
plays whatever valid action it is given. An action that is not an integer in 0..24 raises
:class:`InvalidActionError` (a ``gymnasium.error.InvalidAction`` and a ``ValueError``) naming it.

Episode end comes from the core: ``terminated`` on a collision or the goal (and on a time-out in
the ``reference`` preset, as the original); ``truncated`` on a time-out in ``paper`` (522 steps
left→right, 581 right→left). Bad ``theta``/``preset``/``reward`` raise the presets'
``ValueError``.

Randomness: ``reset(seed=s)`` derives a JAX key from ``s`` (``seed_to_key``; for s < 2³² it is
``jax.random.key(s)``) and threads it through every later reset and step, so the same seed and
actions give the same episode. (The single env draws its pedestrian's uniforms from that key
``DRAW_BLOCK`` steps at a time and feeds them to ``jaxcross.step_with_draws``: a key split per
step would cost more than the step itself on a CPU.) ``options={"direction": 0 | 1}`` fixes the
scenario of that reset (0 left→right, 1 right→left); the constructor's ``direction`` fixes it
for every reset; otherwise it is drawn.

The vector env (``CrossingVectorEnv``, ``vector_entry_point`` of the registration) steps all N
envs in one jitted, vmapped ``jaxcross.step_auto_with_draws`` call and resets finished envs in
the same step (``AutoresetMode.SAME_STEP``): the returned observation of a finished env is the
first of its next episode; ``info["final_obs"]`` holds the finished episode's last observation
as a dense float32 (N, 14) array (not ``SyncVectorEnv``'s object array: index it with the mask)
and ``info["final_info"]`` its step info (its ``action_mask`` is the final observation's), both
valid where ``info["_final_obs"]`` is True. Every other info key ``k`` comes with ``_k``.

The jitted core functions live at module level: traced ``EnvParams`` make one compilation serve
every preset, θ and reward kind (one per batch size for the vector env).

Rendering (``render_mode="rgb_array"`` → (480, 640, 3) uint8, ``"human"`` → a Pygame window at
``metadata["render_fps"]``) goes through ``jaxcross.view.render``, imported only when rendering. The
vector env renders ``rgb_array`` only, as Gymnasium's vector API expects: ``render()`` returns a
tuple of one frame per env (like ``SyncVectorEnv``), what the vector ``RecordVideo`` and
``HumanRendering`` wrappers take; a frame costs a few milliseconds, so render a small N.
"""


from __future__ import annotations

import gymnasium

from jaxcross.gym import kernels
from jaxcross.gym.kernels import seed_to_key
from jaxcross.gym.single import CrossingEnv
from jaxcross.gym.spaces import (
    InvalidActionError,
    observation_bounds,
    scale_observation,
    scaled_observation_bounds,
)
from jaxcross.gym.vector import CrossingVectorEnv

ENV_ID = "jaxcross/Crossing-v0"


def register_envs() -> None:
    """Register ``jaxcross/Crossing-v0`` (single and vector entry points); safe to call twice."""
    if ENV_ID not in gymnasium.registry:
        gymnasium.register(
            id=ENV_ID,
            entry_point="jaxcross.gym:CrossingEnv",
            vector_entry_point="jaxcross.gym:CrossingVectorEnv",
        )



register_envs()

__all__ = [
    "ENV_ID",
    "CrossingEnv",
    "CrossingVectorEnv",
    "InvalidActionError",
    "kernels",
    "observation_bounds",
    "register_envs",
    "scale_observation",
    "scaled_observation_bounds",
    "seed_to_key",
]
