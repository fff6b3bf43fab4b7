"""``gym.make_vec("prevlane/LaneKeeping-v0", num_envs=N, vectorization_mode="vector_entry_point")``:
N lane-keeping episodes on one :class:`prevlane.loop.BatchClosedLoop`, without highway-env.

Episode ``i`` is a :class:`~prevlane.envs.LaneKeepingEnv` of the same configuration whose scene
is left out (no highway-env road, vehicles or drawing) and whose closed loop is row ``i`` of the
batch: its road, previews, observation, reward, termination, truncation and info are those of
the single environment, code for code, and the plants of all rows advance in one call per step.
With ``filter`` every action goes through that row's
:class:`~prevlane.envs.SafetyFilterWrapper` (one filter per row, as N wrapped environments;
its info fields are added). So the vector environment equals gymnasium's ``SyncVectorEnv`` over
N such environments step for step (``tests/envs/test_vector.py``).

Autoreset: ``AutoresetMode.NEXT_STEP`` (gymnasium's default, ``metadata["autoreset_mode"]``):
the step after an episode terminates or is truncated resets it (its action is ignored) and
returns the reset observation and info with reward 0 and both flags False. ``reset(seed=s)``
seeds episode ``i`` with ``s + i`` (or takes a list of N seeds), as ``SyncVectorEnv`` does.

Not supported here (each raises a :class:`~prevlane.errors.ConfigurationError` that points to
``vectorization_mode="sync"``): rendering, ``traffic`` (highway-env vehicles),
``departure_warning`` and a CommonRoad ``plant``.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from prevlane.envs.config import LaneKeepingConfig
from prevlane.envs.lane_keeping import LaneKeepingEnv
from prevlane.envs.wrapper import SafetyFilterWrapper
from prevlane.errors import ConfigurationError, PrevlaneRuntimeError, ShapeError
from prevlane.loop import BatchClosedLoop, ClosedLoop, StepRecord

__all__ = ["LaneKeepingVectorEnv"]

_SYNC = 'use gym.make_vec(..., vectorization_mode="sync") for it'


class _NoVehicle:
    """What the single environment's info reads of its (absent) highway-env ego."""

    crashed = False


class _RowLoop:
    """The closed loop of one row as the single environment sees it: the row's
    :class:`ClosedLoop` (state, step, preview, inputs in flight), whose step the vector
    environment has already taken with the whole batch (:meth:`step` returns its record)."""

    __slots__ = ("episode", "record")

    def __init__(self, episode: ClosedLoop) -> None:
        self.episode = episode
        self.record: StepRecord | None = None

    @property
    def x(self) -> np.ndarray:
        return self.episode.x

    @property
    def k(self) -> int:
        return self.episode.k

    @property
    def preview(self) -> Any:
        return self.episode.preview

    @property
    def inputs_in_flight(self) -> np.ndarray:
        return self.episode.inputs_in_flight

    def step(self, action: Any) -> StepRecord:
        record, self.record = self.record, None
        if record is None:
            raise PrevlaneRuntimeError(
                "an episode of the vector environment is stepped by LaneKeepingVectorEnv.step"
            )
        return record


class _RowEnv(LaneKeepingEnv):
    """A :class:`LaneKeepingEnv` without its highway-env scene, whose closed loop is row
    ``row`` of ``batch`` once that exists (:meth:`_start_loop`)."""

    def __init__(self, config: LaneKeepingConfig) -> None:
        self.batch: BatchClosedLoop | None = None
        self.row = 0
        super().__init__(config)
        self.vehicle = _NoVehicle()  # type: ignore[assignment]

    def _setup_scene(self, road: Any, rng: Any) -> None:
        self._traffic = []

    def _place_ego(self) -> None:
        return None

    def _start_loop(self, x0: np.ndarray) -> None:
        if self.batch is None:  # built, before the batch: a loop of its own
            super()._start_loop(x0)
            return
        episode = self.batch.restart(
            self.row, self._yaw_rates, x0, u_max=self.u_max, observed=self._observed_rates
        )
        self._loop = _RowLoop(episode)  # type: ignore[assignment]
        self._follow_loop()


class LaneKeepingVectorEnv(VectorEnv):
    """``num_envs`` lane-keeping episodes stepped together (see the module docstring).

    ``config`` and ``**keys``: the keys of :class:`~prevlane.envs.config.LaneKeepingConfig`,
    as for :class:`~prevlane.envs.LaneKeepingEnv`, the same for every episode; ``filter``:
    None, or a name of :data:`prevlane.envs.WRAPPER_FILTERS` with ``filter_options`` (the
    keyword arguments of :class:`~prevlane.envs.SafetyFilterWrapper`) to filter every action.
    Observations (N, 4 + N_preview + 1), actions (N, 1) rad, rewards (N,), flags (N,).
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        num_envs: int,
        config: Any = None,
        *,
        render_mode: str | None = None,
        filter: str | None = None,  # noqa: A002 - the wrapper's name for it
        filter_options: dict[str, Any] | None = None,
        **keys: Any,
    ) -> None:
        if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
            raise ConfigurationError(
                f"num_envs must be an integer >= 1, got {num_envs!r}", field="num_envs"
            )
        if render_mode is not None:
            raise ConfigurationError(
                f"the native vector environment does not render (render_mode={render_mode!r}); "
                f"{_SYNC}",
                field="render_mode",
            )
        cfg = LaneKeepingConfig.from_mapping(config, **keys)
        if cfg.traffic:
            raise ConfigurationError(
                f"config['traffic'] = {cfg.traffic}: the native vector environment has no "
                f"highway-env vehicles; {_SYNC}",
                field="traffic",
            )
        if cfg.departure_warning:
            raise ConfigurationError(
                f"config['departure_warning'] is not available in the native vector "
                f"environment; {_SYNC}",
                field="departure_warning",
            )
        if cfg.plant != "linear":
            raise ConfigurationError(
                f"config['plant'] = {cfg.plant!r}: the native vector environment steps the "
                f"linear bicycle only; {_SYNC}",
                field="plant",
            )
        if filter_options and filter is None:
            raise ConfigurationError(
                "filter_options need a filter (filter='prev', ...)", field="filter_options"
            )
        self.num_envs = num_envs
        self.config = cfg
        self.render_mode = None
        self.envs = [_RowEnv(cfg) for _ in range(num_envs)]
        first = self.envs[0]
        self.batch = BatchClosedLoop(
            first.stepper,
            [env._yaw_rates for env in self.envs],
            np.zeros((num_envs, first.system.n_states)),
            u_max=first.u_max,
            source="the policy",
            input_delay=first.input_delay,
            observed=[env._observed_rates for env in self.envs],
        )
        for i, env in enumerate(self.envs):
            env.batch, env.row = self.batch, i
            env._loop = _RowLoop(self.batch.episodes[i])  # type: ignore[assignment]
        self.wrappers = (
            None
            if filter is None
            else [SafetyFilterWrapper(env, filter, **(filter_options or {})) for env in self.envs]
        )
        self.single_observation_space = first.observation_space
        self.single_action_space = first.action_space
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._autoreset = np.zeros(num_envs, dtype=np.bool_)

    @property
    def _steppers(self) -> list[Any]:
        """Each row as the policy sees it: its wrapper, or the environment itself."""
        return self.envs if self.wrappers is None else self.wrappers

    def reset(
        self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset every episode: seed ``s + i`` for an int ``s``, a list of ``num_envs`` seeds,
        or None; ``options`` as :meth:`LaneKeepingEnv.reset`'s, the same for all."""
        if seed is None or isinstance(seed, int):
            seeds = [None if seed is None else seed + i for i in range(self.num_envs)]
        else:
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise ConfigurationError(
                    f"seed must be an int, None or {self.num_envs} seeds, got {len(seeds)}",
                    field="seed",
                )
        infos: dict[str, Any] = {}
        observations = []
        for i, (row, single) in enumerate(zip(self._steppers, seeds, strict=True)):
            obs, info = row.reset(seed=single, options=options)
            observations.append(obs)
            infos = self._add_info(infos, info, i)
        self._autoreset[:] = False
        return np.stack(observations), infos

    def step(
        self, actions: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """One control period of every episode that is running; an episode that ended at the
        previous step is reset instead (NEXT_STEP autoreset)."""
        N = self.num_envs
        try:
            given = np.asarray(actions, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ShapeError(
                f"actions must have shape ({N}, 1) (steering, rad), got {actions!r}",
                field="actions",
            ) from exc
        if given.shape not in ((N, 1), (N,)):
            raise ShapeError(
                f"actions must have shape ({N}, 1) (steering, rad), got {given.shape}",
                field="actions",
            )
        given = given.reshape(N, 1)
        running = ~self._autoreset
        inputs = given.copy()
        results: list[Any] = [None] * N
        if self.wrappers is not None:
            for i in np.flatnonzero(running):
                result = self.wrappers[i].filter_action(given[i])
                results[i] = result
                inputs[i] = result.u
        records = self.batch.step(inputs, active=running)
        observations = np.empty((N, *self.single_observation_space.shape))
        rewards = np.zeros(N)
        terminations = np.zeros(N, dtype=np.bool_)
        truncations = np.zeros(N, dtype=np.bool_)
        infos: dict[str, Any] = {}
        for i, env in enumerate(self.envs):
            if running[i]:
                env._loop.record = records[i]
                obs, reward, terminated, truncated, info = env.step(inputs[i])
                if self.wrappers is not None:
                    wrapper = self.wrappers[i]
                    wrapper.last_result = results[i]
                    wrapper._fields = wrapper._filter_fields(results[i])
                    info = {**info, **wrapper._fields}
                rewards[i] = reward
                terminations[i], truncations[i] = terminated, truncated
            else:
                obs, info = self._steppers[i].reset()
            observations[i] = obs
            infos = self._add_info(infos, info, i)
        self._autoreset = terminations | truncations
        return observations, rewards, terminations, truncations, infos

    def close_extras(self, **kwargs: Any) -> None:
        for env in self.envs:
            env.close()


def make_vector(num_envs: int, **kwargs: Any) -> gym.vector.VectorEnv:
    """The vector entry point of ``prevlane/LaneKeeping-v0`` (:class:`LaneKeepingVectorEnv`)."""
    return LaneKeepingVectorEnv(num_envs, **kwargs)
