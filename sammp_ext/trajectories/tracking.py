"""Trajectories from a sequence of mixtures: optimal-transport paths through the modes.

For each agent:

1. the modes of every step's density (``modes``), seeded from the component means and
   from the previous step's modes moved by the typical step; every component
   belongs to the mode its mean climbs to, and a mode's mass is its components' weight;
2. the gated optimal plan between the components of consecutive steps (``plan``), summed
   into a plan between the modes: ``Q[k, l]`` is the mass that moves from the basin of mode
   k to the basin of mode l (gated transport is left out);
3. one trajectory per final mode of positive mass, traced back step by step through the
   predecessor that sends it the most mass (the nearest mode after the typical step where
   no allowed mass arrives). Branches that merge share their end; a mode that splits gives
   trajectories sharing their start. A trajectory's probability is its final mode's mass,
   so probabilities sum to 1.

Per step a trajectory has its mode's position, the moment-matched covariance of the mode's
components and the component with the largest responsibility at the mode. ``interpolate``
gives positions between steps along the McCann (W2 geodesic) path between the Gaussians of
consecutive steps.

The plans are computed for a chunk of agents at once (``plan.step_plans``); the modes and the
linking then run agent by agent in compiled code (``track_kernel.track_agents``).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from sammp_ext.errors import ConfigError, DataError
from sammp_ext.progress import progress_bar
from sammp_ext.trajectories.gaussians import full2, mccann, packed2
from sammp_ext.trajectories.mixture import Mixtures, validate_mixtures
from sammp_ext.trajectories.modes import ModeParams, mixture_terms, pair_midpoints
from sammp_ext.trajectories.plan import Solver, StepPlans, step_plans
from sammp_ext.trajectories.track_kernel import track_agents

# a climb that comes this close to a maximum an earlier seed of its step found stops there
# [local standard deviations]; see mode_kernels.climb_point
SHORTCUT_SD = 1e-3


@dataclass(frozen=True)
class TrackingParams:
    """Parameters of ``track_modes`` (metres per forecast step where not said otherwise)."""

    gate_lateral: float | None = 1.5  # max sideways move of transported mass per step; None: off
    gate_longitudinal: float | None = None  # max departure from the typical step along the heading
    gate_window: int = 2  # the heading is the mixture mean's chord over +-this many steps
    gate_min_step: float = 0.05  # chords shorter than this per step give no heading
    solver: Solver = "batch"  # exact OT solver: "batch" (emd_batch) or "pot" (ot.emd loop)
    seed_previous: bool = True  # also climb from the previous step's modes
    pair_seeds: bool = False  # also climb from precision-weighted midpoints of component pairs
    mode_tol: float = 1e-5  # a climb has converged when its step is shorter than this
    mode_max_iter: int = 100  # mode-search iterations at most per seed
    mode_accelerate: bool = True  # Newton / over-relaxed steps (False: the plain fixed point)
    merge_tol: float = 0.05  # end points closer than this are one mode
    hessian_rtol: float = 1e-9  # negative-definiteness margin of the Hessian test (relative)
    weight_tol: float = 1e-4  # tolerance on the weights summing to 1 (they are renormalised)
    min_weight: float = 0.02  # components lighter than this at a step are dropped first
    chunk: int = 512  # agents processed together (memory ~ 0.04 MB per agent)

    def __post_init__(self) -> None:
        positive = {
            "gate_lateral": self.gate_lateral,
            "gate_longitudinal": self.gate_longitudinal,
            "mode_tol": self.mode_tol,
            "merge_tol": self.merge_tol,
            "weight_tol": self.weight_tol,
        }
        for name, value in positive.items():
            if value is not None and not value > 0:
                raise ConfigError(f"TrackingParams.{name} must be > 0 (or None), got {value}")
        for name in ("gate_window", "mode_max_iter", "chunk"):
            if getattr(self, name) < (0 if name == "gate_window" else 1):
                raise ConfigError(f"TrackingParams.{name} is too small: {getattr(self, name)}")
        if self.solver not in ("batch", "pot"):
            raise ConfigError(
                f"TrackingParams.solver must be 'batch' or 'pot', got {self.solver!r}"
            )

    def mode_params(self) -> ModeParams:
        return ModeParams(
            tol=self.mode_tol,
            max_iter=self.mode_max_iter,
            merge_tol=self.merge_tol,
            hessian_rtol=self.hessian_rtol,
            pair_seeds=self.pair_seeds,
            accelerate=self.mode_accelerate,
        )


@dataclass(frozen=True)
class Trajectories:
    """K trajectories of one agent over T steps, most probable first.

    ``probability`` (K,) sums to 1; ``positions`` (K, T, 2) [m]; ``covariances``
    (K, T, 2, 2) [m^2]; ``components`` (K, T) the dominant component index at each step;
    ``members`` (K, T, M) the components of the mode the trajectory passes through.
    """

    probability: np.ndarray
    positions: np.ndarray
    covariances: np.ndarray
    components: np.ndarray
    members: np.ndarray

    def __len__(self) -> int:
        return len(self.probability)


@dataclass(frozen=True)
class TrajectoryBatch(Sequence[Trajectories]):
    """The trajectories of N agents, flat: row i belongs to agent ``agent[i]``.

    Same fields as ``Trajectories`` with a leading axis of all trajectories (sorted by agent,
    then by decreasing probability); ``batch[i]`` is agent i's ``Trajectories``.
    """

    agent: np.ndarray
    probability: np.ndarray
    positions: np.ndarray
    covariances: np.ndarray
    components: np.ndarray
    members: np.ndarray
    n_agents: int

    @property
    def counts(self) -> np.ndarray:
        """(N,) trajectories per agent."""
        return np.bincount(self.agent, minlength=self.n_agents)

    @property
    def offsets(self) -> np.ndarray:
        """(N + 1,) row where each agent's trajectories start."""
        return np.concatenate([[0], np.cumsum(self.counts)])

    def __len__(self) -> int:
        return self.n_agents

    def __getitem__(self, i: int) -> Trajectories:  # type: ignore[override]
        if not isinstance(i, int | np.integer):
            raise TypeError("TrajectoryBatch is indexed by agent number")
        if not -self.n_agents <= i < self.n_agents:
            raise IndexError(f"agent {i} out of range for {self.n_agents} agents")
        i = int(i) % self.n_agents
        lo, hi = np.searchsorted(self.agent, [i, i + 1])
        rows = slice(lo, hi)
        return Trajectories(
            self.probability[rows],
            self.positions[rows],
            self.covariances[rows],
            self.components[rows],
            self.members[rows],
        )

    def __iter__(self) -> Iterator[Trajectories]:
        return (self[i] for i in range(self.n_agents))

    @classmethod
    def concatenate(cls, parts: Sequence[TrajectoryBatch]) -> TrajectoryBatch:
        offsets = np.cumsum([0] + [p.n_agents for p in parts])
        return cls(
            agent=np.concatenate([p.agent + o for p, o in zip(parts, offsets, strict=False)]),
            probability=np.concatenate([p.probability for p in parts]),
            positions=np.concatenate([p.positions for p in parts]),
            covariances=np.concatenate([p.covariances for p in parts]),
            components=np.concatenate([p.components for p in parts]),
            members=np.concatenate([p.members for p in parts]),
            n_agents=int(offsets[-1]),
        )


def _track(mx: Mixtures, params: TrackingParams) -> TrajectoryBatch:
    plans = step_plans(
        mx.means,
        mx.covs,
        mx.weights,
        params.gate_lateral,
        params.gate_longitudinal,
        params.gate_window,
        params.gate_min_step,
        params.solver,
    )
    return _modes_and_links(mx, plans, params)


def _modes_and_links(mx: Mixtures, plans: StepPlans, params: TrackingParams) -> TrajectoryBatch:
    """The modes of every step and the trajectories through them, agent by agent
    (``track_kernel.track_agents``)."""
    n, t_len, m = mx.shape
    terms = mixture_terms(mx.means, mx.covs, mx.weights)
    if params.pair_seeds and m > 1:
        extra = pair_midpoints(mx.means, mx.covs)
    else:
        extra = np.zeros((n, t_len, 0, 2))
    rows = n * m  # at most M trajectories per agent: a mode of positive mass holds a component
    out = TrajectoryBatch(
        agent=np.empty(rows, dtype=np.intp),
        probability=np.empty(rows),
        positions=np.empty((rows, t_len, 2)),
        covariances=np.empty((rows, t_len, 2, 2)),
        components=np.empty((rows, t_len), dtype=np.intp),
        members=np.empty((rows, t_len, m), dtype=bool),
        n_agents=n,
    )
    mp = params.mode_params()
    used = track_agents(
        terms.mean, terms.prec, terms.logc, mx.covs, mx.weights, extra, plans.plan,
        plans.allowed, plans.step, params.seed_previous, mp.tol, mp.max_iter, mp.accelerate,
        mp.hessian_rtol, mp.merge_tol**2, SHORTCUT_SD**2, out.agent, out.probability,
        out.positions, out.covariances, out.components, out.members,
    )  # fmt: skip
    return TrajectoryBatch(
        agent=out.agent[:used].copy(),
        probability=out.probability[:used].copy(),
        positions=out.positions[:used].copy(),
        covariances=out.covariances[:used].copy(),
        components=out.components[:used].copy(),
        members=out.members[:used].copy(),
        n_agents=n,
    )


def track_modes_batch(
    mixtures: np.ndarray,
    params: TrackingParams | None = None,
    progress: bool = True,
    workers: int = 1,
    **overrides: Any,
) -> TrajectoryBatch:
    """Trajectories of N agents from mixture sequences ``(N, T, M, 6)``.

    ``overrides`` replace fields of ``params`` (e.g. ``solver="pot"``); ``progress`` shows a
    tqdm bar over the agents. Agents are processed ``params.chunk`` at a time, on ``workers``
    threads (numpy releases the GIL in its loops, so 2 workers can use 2 cores). Raises
    ``DataError`` (naming the agent, step and component) on malformed mixtures, before any
    tracking.
    """
    params = replace(TrackingParams() if params is None else params, **overrides)
    arr = np.asarray(mixtures, dtype=np.float64)
    if arr.ndim != 4 or arr.shape[-1] != 6:
        raise DataError(
            f"track_modes_batch: expected mixtures (N, T, M, 6), got shape {arr.shape} "
            "(track_modes takes one agent's (T, M, 6))"
        )
    if len(arr) == 0:
        return _empty(arr.shape)
    chunks = [
        validate_mixtures(arr[s : s + params.chunk], params.weight_tol, s).pruned(params.min_weight)
        for s in range(0, len(arr), params.chunk)
    ]
    bar = progress_bar(total=len(arr), desc="tracking", unit="agent", disable=not progress)

    def run(mx: Mixtures) -> TrajectoryBatch:
        out = _track(mx, params)
        bar.update(mx.shape[0])
        return out

    if workers > 1:
        with ThreadPoolExecutor(max_workers=workers) as pool:
            parts = list(pool.map(run, chunks))
    else:
        parts = [run(mx) for mx in chunks]
    bar.close()
    return TrajectoryBatch.concatenate(parts)


def _empty(shape: tuple[int, ...]) -> TrajectoryBatch:
    _, t, m, _ = shape
    return TrajectoryBatch(
        agent=np.zeros(0, dtype=np.intp),
        probability=np.zeros(0),
        positions=np.zeros((0, t, 2)),
        covariances=np.zeros((0, t, 2, 2)),
        components=np.zeros((0, t), dtype=np.intp),
        members=np.zeros((0, t, m), dtype=bool),
        n_agents=0,
    )


def track_modes(
    mixture: np.ndarray, params: TrackingParams | None = None, **overrides: Any
) -> Trajectories:
    """Trajectories of one agent from its mixture sequence ``(T, M, 6)``.

    ``overrides`` replace fields of ``params`` (e.g. ``gate_lateral=None``).
    """
    arr = np.asarray(mixture, dtype=np.float64)
    if arr.ndim != 3 or arr.shape[-1] != 6:
        raise DataError(
            f"track_modes: expected a mixture sequence (T, M, 6), got shape {arr.shape}"
        )
    params = replace(TrackingParams() if params is None else params, **overrides)
    return track_modes_batch(arr[None], params, progress=False)[0]


def interpolate(trajectories: Trajectories, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions (K, S, 2) and covariances (K, S, 2, 2) at fractional steps ``times`` (S,)
    in [0, T-1], along the McCann interpolation between the Gaussians of the two
    surrounding steps."""
    times = np.atleast_1d(np.asarray(times, dtype=np.float64))
    t_len = trajectories.positions.shape[1]
    if (
        not np.all(np.isfinite(times))
        or times.min(initial=0.0) < 0
        or times.max(initial=0.0) > t_len - 1
    ):
        raise DataError(f"interpolate: times must lie in [0, {t_len - 1}], got {times}")
    lo = np.minimum(np.floor(times).astype(np.intp), max(t_len - 2, 0))
    hi = np.minimum(lo + 1, t_len - 1)
    frac = times - lo
    pos, cov = trajectories.positions, packed2(trajectories.covariances)
    mean, c = mccann(
        pos[:, lo],
        cov[:, lo],
        pos[:, hi],
        cov[:, hi],
        np.broadcast_to(frac, (len(pos), len(times))),
    )
    return mean, full2(c)
