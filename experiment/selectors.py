"""Which variant the next adaptive trial shows: the study's Algorithm 1, or a Bayesian model.

A selector sees only adaptive trials (``observe``: the θ shown and its three stored ratings) and
answers ``choose``: the θ of the next adaptive trial. The session (``experiment.session``) keeps
the study's design around it: every block starts on the linear model and control trials never
reach the selector.

* ``paper`` — Algorithm 1: Eq. 4 of the last ratings (``jaxcross.spec.likert_to_theta``),
  whatever car was rated. It remembers only those ratings.
* ``bayes`` — a per-participant Gaussian-process model of each aspect's rating over the 125
  variants (:class:`BayesSelector`). Its beliefs carry across blocks (a participant's preference
  does not reset with the block; only the car shown at a block's start does). It picks the next
  variant by Thompson sampling — one draw of the mean of the three aspects from the posterior, its
  argmax — except on the last adaptive trial of a block, which shows the posterior-mean best
  (the block ends on the car the model believes in, as a recommendation). Options
  (``make_selector(..., prior=, features=)``): a population ``Prior`` — the beliefs start from
  the mean rating function of earlier participants (``population_prior``) instead of "no
  opinion", and their own GP uses the deviation kernel fitted to how those participants differed
  from it (``fit_deviation``) — and ``features`` — each variant's measured behaviour, over
  which the joint effect is smooth instead of over θ.

Everything is a deterministic function of the observations and the session seed (a Thompson draw
uses ``numpy.random.default_rng((seed, STREAM, trial))``), so a session replayed from its stored
rows holds exactly the beliefs of an uninterrupted one. ``state()`` is that state as plain JSON.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np
from scipy import linalg, optimize
from threadpoolctl import ThreadpoolController

from jaxcross.spec import likert_to_theta, variant_grid

SELECTORS = ("paper", "bayes")
STREAM = 7_919  # separates the selector's draws from every other use of the session seed
_GRID = np.array([v.theta for v in variant_grid()])  # the 125 θ, speed-major
_INDEX = {tuple(int(v) for v in t): i for i, t in enumerate(_GRID)}
_THREADS = ThreadpoolController()
"""The selector's matrices are at most 125 × 125: one BLAS thread is faster, and on a loaded CPU
a threaded BLAS waiting for its other threads made the p99 selection time 70 ms instead of 15."""


class PaperSelector:
    """Algorithm 1 (Eq. 4): the next θ is the binned last ratings."""

    name = "paper"

    def __init__(self, seed: int = 0):
        self._last: tuple[float, float, float] | None = None

    def observe(self, theta, ratings, trial: int) -> None:
        self._last = tuple(float(r) for r in ratings)  # type: ignore[assignment]

    def choose(self, trial: int, last_in_block: bool) -> tuple[int, int, int]:
        if self._last is None:
            raise RuntimeError("Algorithm 1 needs the ratings of an adaptive trial first")
        return tuple(int(likert_to_theta(r)) for r in self._last)  # type: ignore[return-value]

    def state(self) -> dict:
        return {"selector": self.name,
                "last_ratings": None if self._last is None else list(self._last)}


@dataclass(frozen=True)
class Kernel:
    """Prior of one aspect's rating over θ: a participant's overall level (constant), a smooth
    effect of the aspect's own exponent (the study's premise: each exponent shapes its aspect),
    and a smooth joint effect of all three; plus per-trial noise (the rater's noise and mood,
    and the car behaving differently from one crossing to the next). Ratings units (−3…3)."""

    level_sd: float = 1.0  # sd of the participant's overall level
    own_sd: float = 0.7  # sd of the effect of the aspect's own exponent
    own_length: float = 1.5  # its length scale, θ steps
    joint_sd: float = 0.6  # sd of the joint effect of all three exponents
    joint_length: float = 1.0  # its length scale, θ steps (Euclidean in θ)
    noise_sd: float = 1.0  # sd of one rating around the participant's mean for that car

    def matrix(self, aspect: int, features: np.ndarray | None = None) -> np.ndarray:
        """float[125, 125]: the prior covariance of aspect ``aspect`` over the grid. With
        ``features`` (float[125, F], each variant's measured behaviour in sd units), the joint
        effect is smooth in behaviour instead of in θ."""
        own = (_GRID[:, None, aspect] - _GRID[None, :, aspect]) ** 2
        x = _GRID if features is None else np.asarray(features, float)
        joint = ((x[:, None, :] - x[None, :, :]) ** 2).sum(-1)
        return (self.level_sd ** 2
                + self.own_sd ** 2 * np.exp(-0.5 * own / self.own_length ** 2)
                + self.joint_sd ** 2 * np.exp(-0.5 * joint / self.joint_length ** 2))


@dataclass(frozen=True)
class Prior:
    """A population prior: the mean rating of each aspect for every variant, learnt from earlier
    participants' adaptive trials (``population_prior``), which a new participant's beliefs
    start from instead of 0 (hierarchical preference model: person = population + deviation)."""

    mean: np.ndarray  # float[125, 3], ratings units
    participants: int  # how many earlier participants it was fitted on
    trials: int  # how many of their adaptive trials
    source: Mapping | None = None  # where it came from (``experiment.prior``: folder, sessions)
    deviation: Kernel | None = None  # a participant's deviation from it (``fit_deviation``)

    def state(self) -> dict:
        """As JSON; the mean at full precision, so ``from_state`` gives back the very prior."""
        return {"participants": self.participants, "trials": self.trials,
                "source": None if self.source is None else dict(self.source),
                "deviation": None if self.deviation is None else _fields(self.deviation),
                "mean": self.mean.tolist()}

    @classmethod
    def from_state(cls, state: Mapping) -> Prior:
        """The prior a ``state()`` (as saved in ``selector.json``) describes; ValueError if it
        is not one."""
        try:
            mean = np.asarray(state["mean"], float)
            participants, trials = int(state["participants"]), int(state["trials"])
        except (KeyError, TypeError, ValueError):
            raise ValueError("the saved population prior is not one (mean, participants, "
                             "trials)") from None
        if mean.shape != (len(_GRID), 3) or not np.isfinite(mean).all():
            raise ValueError(f"the saved population prior's mean is {mean.shape}, not a finite "
                             f"({len(_GRID)}, 3)")
        try:
            deviation = None if state.get("deviation") is None else Kernel(**state["deviation"])
        except TypeError:
            raise ValueError("the saved population prior's deviation is not a kernel") from None
        return cls(mean, participants, trials, state.get("source"), deviation)


def population_prior(sessions: Sequence[Sequence[tuple]], kernel: Kernel | None = None,
                     deviation: Kernel | None = None) -> Prior:
    """The population's mean rating function from earlier participants' observations
    (``sessions``: per participant, (θ, ratings) of each adaptive trial), and how far one
    participant deviates from it.

    The mean: GP regression of every observation pooled (``kernel`` over θ), each treated as the
    population mean plus that participant's deviation (of the kernel's variance) plus rating
    noise, as if independent; with many participants it is close to each variant's average
    rating, with few it shrinks toward 0 (no opinion). Exact: a 125-variant solve on per-variant
    sums. The deviation: ``deviation`` if given, else fitted to the earlier participants
    (``fit_deviation``) — the kernel a new participant's own GP then uses."""
    kernel = kernel or Kernel()
    matrices = [kernel.matrix(a) for a in range(3)]
    count, total = _sums(sessions)
    mean = _pooled_mean(count, total, kernel, matrices)
    if deviation is None:
        deviation = fit_deviation(sessions, kernel, matrices)
    return Prior(mean, sum(1 for obs in sessions if len(obs)), int(count.sum()),
                 deviation=deviation)


def _sums(sessions) -> tuple[np.ndarray, np.ndarray]:
    """(count float[125], sum of ratings float[125, 3]) of every observation of ``sessions``."""
    count, total = np.zeros(len(_GRID)), np.zeros((len(_GRID), 3))
    for obs in sessions:
        for theta, ratings in obs:
            i = _INDEX[tuple(int(v) for v in theta)]
            count[i] += 1
            total[i] += np.asarray(ratings, float)
    return count, total


def _pooled_mean(count, total, kernel: Kernel, matrices) -> np.ndarray:
    mean = np.zeros((len(_GRID), 3))
    seen = np.flatnonzero(count)
    if len(seen):
        spread = kernel.level_sd ** 2 + kernel.own_sd ** 2 + kernel.joint_sd ** 2
        noise = (kernel.noise_sd ** 2 + spread) / count[seen]
        for a, k in enumerate(matrices):
            factor = linalg.cho_factor(k[np.ix_(seen, seen)] + np.diag(noise), lower=True)
            mean[:, a] = k[:, seen] @ linalg.cho_solve(factor, total[seen, a] / count[seen])
    return mean


_AMPLITUDES = ("level_sd", "own_sd", "joint_sd", "noise_sd")
_AMPLITUDE_BOUNDS = (0.02, 3.0)
_FIT_PARTICIPANTS = 40
"""At most this many participants' residuals (the last ones) fit the four amplitudes: ~5,000
ratings pin four numbers, and each one more costs time at a session's start (~0.1 s each here)."""


def fit_deviation(sessions: Sequence[Sequence[tuple]], kernel: Kernel | None = None,
                  matrices=None) -> Kernel | None:
    """``kernel`` with its four amplitudes (level, own, joint, noise sd) fitted to how earlier
    participants deviate from the population (type-II maximum likelihood, ``scipy.optimize``
    L-BFGS-B with the exact gradient); None with fewer than 2 participants.

    Each participant's ratings minus the population mean fitted without them (leave-one-out, so
    a participant's own ratings do not shrink their deviation) are one draw of the GP; the log
    marginal likelihood is summed over participants and aspects. The length scales stay as
    designed: the amplitudes say how much to trust one participant's ratings against the
    population's, which is what a few trials can use (on the benchmark's raters the fit finds a
    rating noise of ~1.6 points, not the 1.0 assumed without data: one car drives differently
    from crossing to crossing and a collision is rated −3)."""
    kernel = kernel or Kernel()
    matrices = matrices or [kernel.matrix(a) for a in range(3)]
    people = [obs for obs in sessions if len(obs)]
    if len(people) < 2:
        return None
    count, total = _sums(people)
    people = people[-_FIT_PARTICIPANTS:]
    n = max(len(obs) for obs in people)
    x, mask = np.zeros((len(people), n), int), np.zeros((len(people), n), bool)
    resid = np.zeros((3, len(people), n))
    for p, obs in enumerate(people):
        own_count, own_total = _sums([obs])
        loo = _pooled_mean(count - own_count, total - own_total, kernel, matrices)
        idx = [_INDEX[tuple(int(v) for v in t)] for t, _ in obs]
        x[p, :len(obs)], mask[p, :len(obs)] = idx, True
        resid[:, p, :len(obs)] = (np.array([r for _, r in obs], float) - loo[idx]).T
    pair = (mask[:, :, None] & mask[:, None, :]).astype(float)
    eye = np.eye(n)[None] * mask[:, :, None]
    pad = np.eye(n)[None] * ~mask[:, :, None]  # unit diagonal where a participant has no trial
    own = [np.exp(-0.5 * (_GRID[:, None, a] - _GRID[None, :, a]) ** 2 / kernel.own_length ** 2)
           for a in range(3)]
    joint = np.exp(-0.5 * ((_GRID[:, None] - _GRID[None]) ** 2).sum(-1) / kernel.joint_length ** 2)
    sub = lambda m: m[x[:, :, None], x[:, None, :]] * pair  # noqa: E731
    parts = [(pair, sub(own[a]), sub(joint), eye) for a in range(3)]

    def nll(log_sd):
        var = np.exp(2 * log_sd)
        value, grad = 0.0, np.zeros(len(var))
        for a in range(3):
            cov = sum(v * m for v, m in zip(var, parts[a], strict=True)) + pad
            inv = np.linalg.inv(cov)
            alpha = (inv @ resid[a][..., None])[..., 0]
            value += 0.5 * (alpha * resid[a]).sum() + 0.5 * np.linalg.slogdet(cov)[1].sum()
            w = inv - alpha[:, :, None] * alpha[:, None, :]
            grad += np.array([(w * m).sum() * v for v, m in zip(var, parts[a], strict=True)])
        return value, grad

    start = np.log([getattr(kernel, k) for k in _AMPLITUDES])
    bounds = [tuple(np.log(_AMPLITUDE_BOUNDS))] * len(start)
    with _THREADS.limit(limits=1, user_api="blas"):
        fit = optimize.minimize(nll, start, jac=True, method="L-BFGS-B", bounds=bounds)
    return replace(kernel, **{k: float(v) for k, v in zip(_AMPLITUDES, np.exp(fit.x),
                                                           strict=True)})


class BayesSelector:
    """Per-participant Gaussian-process beliefs about the ratings of the 125 variants.

    Exact GP regression (three independent aspects, prior mean 0, ``Kernel``), solved with
    ``scipy.linalg`` Cholesky factors of the observations' covariance (at most a few dozen):
    the posterior over all 125 variants is exact. A Thompson draw is a prior draw at the 125
    variants conditioned on the observations (Matheron's rule), so no 125 × 125 factorisation
    is needed between trials (``benchmarks/selector.py`` times it)."""

    name = "bayes"

    def __init__(self, seed: int = 0, kernel: Kernel | None = None,
                 prior: Prior | None = None, features: np.ndarray | None = None):
        self.seed = int(seed)
        self.kernel = kernel or (prior and prior.deviation) or Kernel()
        self.prior = prior
        self.features = None if features is None else np.asarray(features, float)
        self._mean0 = np.zeros((len(_GRID), 3)) if prior is None else prior.mean
        self._prior = np.stack([self.kernel.matrix(a, self.features) for a in range(3)])
        jitter = 1e-8 * np.eye(len(_GRID))  # the RBF matrices are only semi-definite in floats
        self._prior_factor = np.stack([linalg.cholesky(k + jitter, lower=True)
                                       for k in self._prior])
        self._x: list[int] = []
        self._y: list[tuple[float, float, float]] = []
        self._trials: list[int] = []

    def observe(self, theta, ratings, trial: int) -> None:
        self._x.append(_INDEX[tuple(int(v) for v in theta)])
        self._y.append(tuple(float(r) for r in ratings))  # type: ignore[arg-type]
        self._trials.append(int(trial))

    def _solve(self, a: int, y: np.ndarray) -> tuple[np.ndarray, tuple]:
        """(k(grid, x) float[125, n], Cholesky factor of k(x, x) + noise) for aspect ``a``,
        with ``y`` (float[n, ...]) solved against it as the third element's input."""
        x = np.asarray(self._x)
        k = self._prior[a]
        kxx = k[np.ix_(x, x)] + self.kernel.noise_sd ** 2 * np.eye(len(x))
        factor = linalg.cho_factor(kxx, lower=True)
        return k[:, x], factor, linalg.cho_solve(factor, y)

    def posterior(self) -> tuple[np.ndarray, np.ndarray]:
        """(mean float[125, 3], sd float[125, 3]) of each aspect's rating."""
        prior_sd = np.sqrt(np.stack([np.diag(k) for k in self._prior], axis=1))
        if not self._x:
            return self._mean0.copy(), prior_sd
        y = np.asarray(self._y) - self._mean0[self._x]
        mean, var = np.empty((len(_GRID), 3)), prior_sd ** 2
        for a in range(3):
            ksx, factor, alpha = self._solve(a, y[:, a])
            mean[:, a] = self._mean0[:, a] + ksx @ alpha
            v = linalg.solve_triangular(factor[0], ksx.T, lower=True)
            var[:, a] = var[:, a] - (v ** 2).sum(axis=0)
        return mean, np.sqrt(np.clip(var, 0.0, None))

    def choose(self, trial: int, last_in_block: bool) -> tuple[int, int, int]:
        """θ for adaptive trial ``trial``: a Thompson draw's best, or on the last adaptive trial
        of a block the posterior-mean best (ties: the variant nearest linear, then grid order)."""
        with _THREADS.limit(limits=1, user_api="blas"):
            return self._choose(trial, last_in_block)

    def _choose(self, trial: int, last_in_block: bool) -> tuple[int, int, int]:
        if last_in_block:
            return _best(self.posterior()[0].mean(axis=1))
        rng = np.random.default_rng((self.seed, STREAM, int(trial)))
        z = rng.standard_normal((3, len(_GRID)))
        eps = rng.standard_normal((3, len(self._x))) * self.kernel.noise_sd
        draw = np.empty((len(_GRID), 3))
        for a in range(3):  # Matheron: f | y = f + k(., x) (k(x, x) + σ²)⁻¹ (y − f(x) − ε)
            f = self._mean0[:, a] + self._prior_factor[a] @ z[a]
            if self._x:
                resid = np.asarray(self._y)[:, a] - f[self._x] - eps[a]
                ksx, _, alpha = self._solve(a, resid)
                f = f + ksx @ alpha
            draw[:, a] = f
        return _best(draw.mean(axis=1))

    def state(self) -> dict:
        """Observations, settings and the beliefs they imply (posterior mean and sd of each
        aspect for every variant, the mean of the three aspects, the believed best), as JSON."""
        mean, sd = self.posterior()
        return {
            "selector": self.name, "seed": self.seed,
            "kernel": _fields(self.kernel),
            "prior": None if self.prior is None else self.prior.state(),
            "features": None if self.features is None else np.round(self.features, 6).tolist(),
            "observations": [{"trial": t, "theta": [int(v) for v in _GRID[x]],
                              "ratings": list(y)}
                             for t, x, y in zip(self._trials, self._x, self._y, strict=True)],
            "believed_best": list(_best(mean.mean(axis=1))),
            "mean": np.round(mean, 6).tolist(), "sd": np.round(sd, 6).tolist(),
            "overall_mean": np.round(mean.mean(axis=1), 6).tolist(),
        }


def _fields(kernel: Kernel) -> dict:
    return {k: getattr(kernel, k) for k in Kernel.__dataclass_fields__}


def _best(values: np.ndarray) -> tuple[int, int, int]:
    top = np.flatnonzero(values >= values.max() - 1e-12)
    pick = min(top, key=lambda i: (int(np.abs(_GRID[i]).sum()), int(i)))
    return tuple(int(v) for v in _GRID[pick])  # type: ignore[return-value]


def make_selector(name: str, seed: int = 0, **options):
    """A fresh selector by name (``SELECTORS``); ``options`` go to ``BayesSelector`` (``prior``,
    ``features``, ``kernel``)."""
    if name == "paper":
        return PaperSelector(seed)
    if name == "bayes":
        return BayesSelector(seed, **options)
    raise ValueError(f"selector must be one of {SELECTORS}, not {name!r}")


def resumed_options(options: Mapping, snapshot: Mapping | None) -> dict:
    """``make_selector`` options for a session resumed from a saved ``snapshot``
    (``Session.selector_snapshot``): the population prior the snapshot holds (or none) replaces
    any in ``options`` — a resumed session continues with the beliefs it started with, though the
    folder the prior came from may hold more sessions by now. No snapshot: ``options`` as given."""
    state = snapshot.get("state") if isinstance(snapshot, Mapping) else None
    if not isinstance(state, Mapping) or "prior" not in state:
        return dict(options)
    saved = state["prior"]
    return {**options, "prior": None if saved is None else Prior.from_state(saved)}


def same_state(a: dict, b: dict, tol: float = 1e-6) -> bool:
    """Whether two ``state()`` dicts are equal (floats to ``tol``: a snapshot written by one
    process and a replay in another may differ in the last bits of a Cholesky solve)."""
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(same_state(a[k], b[k], tol) for k in a)
    if isinstance(a, Sequence) and not isinstance(a, str) and isinstance(b, Sequence) \
            and not isinstance(b, str):
        return len(a) == len(b) and all(same_state(x, y, tol) for x, y in zip(a, b, strict=True))
    if isinstance(a, float | int) and isinstance(b, float | int) \
            and not isinstance(a, bool) and not isinstance(b, bool):
        return abs(float(a) - float(b)) <= tol * max(1.0, abs(float(a)))
    return a == b
