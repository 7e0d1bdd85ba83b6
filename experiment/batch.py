"""Batched trials for the simulated sessions: ``BatchRunner`` plays one trial per row, every
row at once, in one jitted, vmapped ``lax.scan`` over the shared greedy episode step
(``jaxcross.learn.rollout.play_step``, the step the evaluation uses), the car driven by that
trial's zoo model (greedy, float32, through the safety shield where the session has it) or by a
human recording, the pedestrian by the env's walker
(``jaxcross.core.dynamics.walker_step``) in the participant's walking style, clamped to the
screen as the keys are, with the participant's per-trial draws. The trajectories come back in
the lab session's own format (``experiment.storage``)."""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from experiment.session import LINEAR, TrialPlan, cap_steps
from jaxcross.spec import ESCAPE_HORIZON

OUTCOME_CODES = ("goal", "collision", "timeout", "timeout")  # 3: the recording ran out
CHUNK = 64  # env steps per jitted call; the batch stops after the chunk in which all rows end


class Row(NamedTuple):
    """What drives one row's trial."""

    layers: tuple  # the zoo model's (weight, bias) per layer
    params: Any  # its EnvParams, with the row's walker style
    drive: Any  # int32[longest]: the human recording's actions (a zoo row ignores them)
    drive_length: Any  # int32: how many of them there are


class Trial(NamedTuple):
    """The carry of one row's trial."""

    play: Any  # jaxcross.learn.rollout.Play
    outcome: Any  # int32: an index of OUTCOME_CODES (2 until the trial ends)


class Record(NamedTuple):
    """What a row's trajectory keeps of each step."""

    car: Any  # the car's [left, top]
    ped: Any  # the pedestrian's [left, top, present]
    action: Any  # the action taken
    live: Any  # bool: the step belongs to the trial
    shielded: Any  # bool: the safety shield changed the model's action


class BatchRunner:
    """Runs one trial per row for a fixed number of rows, all in one jitted call.

    Models: every zoo model in stack order; params: one per zoo model (its θ / reward, the
    preset, the step cap), plus the linear shaped params used by human-driven rows, all with the
    env's walker as pedestrian (clamped to the screen); each row walks in its own style
    (``experiment.raters.Walker.vector``) with its own per-step draws (``Walker.draws``).
    With ``shield`` the models drive through the safety shield (``jaxcross.core.shield``, its
    escapes looking ``horizon`` steps ahead), and each trajectory counts the steps on which it
    changed the model's action."""

    def __init__(self, zoo, preset: str = "paper", max_steps: int | None = None, drives=(),
                 shield: bool = False, horizon: int = ESCAPE_HORIZON):
        import jax
        import jax.numpy as jnp

        from jaxcross.core.presets import make_params, walker_params
        from jaxcross.core.types import stack_params

        self.zoo, self.shield = zoo, bool(shield)
        self.horizon = int(horizon)
        self.index = {name: i for i, name in enumerate(zoo.names)}
        def walking(p):  # the walker's leaves; each row sets its own style in _prepare_rows
            return walker_params(cap_steps(p, max_steps), {}, clamp=True)

        params = []
        for m in zoo.models:
            reward = "fixed" if m.reward == "fixed" else "shaped"
            params.append(walking(make_params(preset, m.theta or LINEAR, reward,
                                              **zoo.observation)))
        params.append(walking(make_params(preset, LINEAR, "shaped",
                                          **zoo.observation)))
        self.human_params = len(params) - 1
        self.params = stack_params(params)
        self.horizon = int(np.max(np.asarray(self.params.time_limit)))
        n_layers = len(zoo.network["layers"]) - 1
        self.weights = tuple((jnp.asarray(zoo.weights[f"layer{k}.weight"]),
                              jnp.asarray(zoo.weights[f"layer{k}.bias"]))
                             for k in range(n_layers))
        self.shift = jnp.asarray(zoo.network["input_shift"], jnp.float32)
        self.scale = jnp.asarray(zoo.network["input_scale"], jnp.float32)
        self.drives = {d.name: i for i, d in enumerate(drives)}
        longest = max([len(d.actions) for d in drives] + [1])
        table = np.full((max(1, len(drives)), longest), 24, np.int32)
        lengths = np.zeros(max(1, len(drives)), np.int32)
        for i, d in enumerate(drives):
            table[i, :len(d.actions)] = d.actions
            lengths[i] = len(d.actions)
        self.drive_table, self.drive_lengths = jnp.asarray(table), jnp.asarray(lengths)
        self._prepare = jax.jit(self._prepare_rows)
        self._chunk = jax.jit(self._run_chunk)

    def _prepare_rows(self, weights, all_params, drive_table, drive_lengths, model_idx,
                      param_idx, direction, drive_idx, style):
        """Per-row weights, params (with the row's walker style), recording and initial state
        (the walker at the keyboard spawn)."""
        import jax
        import jax.numpy as jnp

        from jaxcross.core import env
        from jaxcross.core.types import WALKER_PED
        from jaxcross.learn import rollout

        def one(m, p, d, di, w):
            layers = tuple((wt[m], b[m]) for wt, b in weights)
            params = jax.tree.map(lambda x: x[p], all_params)
            w = w.astype(params.walker_low.dtype)
            rows = jnp.broadcast_to(w, params.walker_low.shape)
            params = params.replace(walker_low=rows, walker_high=rows)  # = walker_params(.)
            state = env.initial_state(d, jnp.asarray(env.KEYBOARD_SPAWN), params,
                                      kind=WALKER_PED, walker=w)
            trial = Trial(rollout.start(state), jnp.array(2, jnp.int32))
            return Row(layers, params, drive_table[di], drive_lengths[di]), trial

        return jax.vmap(one)(model_idx, param_idx, direction, drive_idx, style)

    def _run_chunk(self, rows: Row, trial: Trial, t0, use_rec, draws, shift, scale):
        """``CHUNK`` env steps of every row from step ``t0``: (Trial, per-step Record)."""
        import jax
        import jax.numpy as jnp

        from jaxcross.learn import rollout

        def one(row: Row, trial: Trial, rec_on, dr):
            def body(trial: Trial, t):
                play = trial.play
                recorded = row.drive[jnp.minimum(t, row.drive.shape[0] - 1)]
                chosen, shielded = rollout.greedy_choice(row.layers, shift, scale, play.obs,
                                                         self.shield, self.horizon)
                action = jnp.where(rec_on, recorded, chosen)
                out_of_drive = rec_on & (t >= row.drive_length)
                step = rollout.play_step(play, action, dr[jnp.minimum(t, dr.shape[0] - 1)],
                                         row.params, stop=out_of_drive)
                info = step.info
                code = jnp.where(info["collision"], 1, jnp.where(info["goal"], 0, 2))
                ended = step.live & step.after.done
                outcome = jnp.where(ended, code,
                                    jnp.where(~play.done & out_of_drive, 3, trial.outcome))
                features = step.after.obs.features  # the held obs only where not live
                return Trial(step.after, outcome), Record(features[:2], features[8:11],
                                                          info["action"], step.live,
                                                          ~rec_on & shielded)

            return jax.lax.scan(body, trial, t0 + jnp.arange(CHUNK))

        return jax.vmap(one)(rows, trial, use_rec, draws)

    def run(self, plans: list[TrialPlan | None], styles: np.ndarray, draws: np.ndarray
            ) -> list[dict | None]:
        """One trajectory dict per plan (None rows are padding and return None).

        ``styles``: float[rows, WALKER_SIZE], each row's walker (``Walker.vector``); ``draws``:
        float[rows, ≥ horizon, PED_DRAWS], each row's per-step walker uniforms
        (``Walker.draws``)."""
        from jaxcross.core.dynamics import PED_DRAWS
        from jaxcross.core.env import KEYBOARD_SPAWN
        from jaxcross.core.types import CAR_START, WALKER_SIZE

        n = len(plans)
        model_idx = np.zeros(n, np.int32)
        param_idx = np.zeros(n, np.int32)
        direction = np.zeros(n, np.int32)
        use_rec = np.zeros(n, bool)
        drive_idx = np.zeros(n, np.int32)
        for i, plan in enumerate(plans):
            if plan is None:
                continue
            direction[i] = plan.direction_index
            if plan.trial_type == "human":
                use_rec[i], drive_idx[i] = True, self.drives[plan.drive]
                param_idx[i] = self.human_params
            else:
                model_idx[i] = param_idx[i] = self.index[plan.model]
        styles = np.asarray(styles, np.float32)
        draws = np.asarray(draws, np.float32)
        if styles.shape != (n, WALKER_SIZE):
            raise ValueError(f"styles must have shape ({n}, {WALKER_SIZE}), got {styles.shape}")
        if draws.ndim != 3 or draws.shape[0] != n or draws.shape[1] < self.horizon or \
                draws.shape[2] != PED_DRAWS:
            raise ValueError(f"draws must have shape ({n}, >= {self.horizon}, {PED_DRAWS}), "
                             f"got {draws.shape}")
        rows, trial = self._prepare(self.weights, self.params, self.drive_table,
                                    self.drive_lengths, model_idx, param_idx, direction,
                                    drive_idx, styles)
        pieces = []
        for t0 in range(0, self.horizon, CHUNK):  # stop early once every row has ended
            trial, record = self._chunk(rows, trial, np.int32(t0), use_rec, draws, self.shift,
                                        self.scale)
            pieces.append(record)
            if bool(np.all(np.asarray(trial.play.done))):
                break
        car, ped, actions, live, shielded = (
            np.concatenate([np.asarray(p[k]) for p in pieces], axis=1)
            for k in range(len(Record._fields)))
        outcome = np.asarray(trial.outcome)
        results: list[dict | None] = []
        for i, plan in enumerate(plans):
            if plan is None:
                results.append(None)
                continue
            steps = int(live[i].sum())
            car_xy = np.concatenate([CAR_START[direction[i]][None], car[i, :steps]]).astype(int)
            ped_xy = np.concatenate([np.asarray(KEYBOARD_SPAWN, ped.dtype)[None],
                                     ped[i, :steps, :2]])
            present = np.concatenate([[True], ped[i, :steps, 2] > 0])
            ped_list = _numbers(ped_xy)
            if not present.all():
                ped_list = [p if ok else None for p, ok in zip(ped_list, present, strict=True)]
            code = int(outcome[i])
            results.append({
                "car": car_xy.tolist(), "pedestrian": ped_list,
                "actions": actions[i, :steps].tolist(),
                "outcome": OUTCOME_CODES[code],
                "end": ("goal", "collision", "timeout", "end_of_drive")[code],
                "steps": steps,
                "shielded_steps": int(shielded[i, :steps].sum()),
            })
        return results


def _numbers(a: np.ndarray) -> list:
    """Nested lists of an array: ints where every value is whole (keyboard px), else floats."""
    if np.all(a == np.round(a)):
        return a.astype(np.int64).tolist()
    return a.astype(np.float64).tolist()
