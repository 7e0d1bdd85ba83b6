"""jaxcross: the pedestrian-crossing world of the AV-judgement study as pure JAX functions.

    import jax, jaxcross
    params = jaxcross.paper_params(theta=(0, 0, 0))
    obs, state = jaxcross.reset(jax.random.key(0), params)
    obs, state, reward, terminated, truncated, info = jaxcross.step(key, state, action, params)

Names are loaded lazily (PEP 562), so ``import jaxcross.zoo`` — the numpy-only weight loader the
experiment uses — does not pull in JAX.
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

_EXPORTS = {
    "jaxcross.core.types": (
        "EnvParams", "EnvState", "Observation", "check_params", "stack_params",
        "NUM_ACTIONS", "NOOP", "OBS_SIZE", "ACTION_MOVES", "DIRECTION_NAMES",
        "LEFT_TO_RIGHT", "RIGHT_TO_LEFT",
    ),
    "jaxcross.core.presets": (
        "paper_params", "reference_params", "paper_exponent_params", "make_params", "PRESETS",
    ),
    "jaxcross.spec": (
        "theta_to_exponent", "likert_to_theta", "variant_grid", "variant_name", "Variant",
        "THETAS",
    ),
    "jaxcross.core.env": (
        "reset", "reset_to", "step", "step_with_draws", "step_with_pedestrian", "step_auto",
        "observe", "initial_state", "KEYBOARD_SPAWN", "step_auto_with_draws", "advance",
    ),
    "jaxcross.core.actions": ("move_to_action", "moves_to_actions"),
}
_WHERE = {name: module for module, names in _EXPORTS.items() for name in names}
__all__ = sorted(_WHERE)


def __getattr__(name: str):
    if name in _WHERE:
        value = getattr(importlib.import_module(_WHERE[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'jaxcross' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(__all__))
