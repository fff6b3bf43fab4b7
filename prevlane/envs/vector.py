"""``gym.make_vec("prevlane/LaneKeeping-v0", num_envs=N, vectorization_mode="vector_entry_point")``:
N lane-keeping episodes on one :class:`prevlane.loop.BatchClosedLoop`, without highway-env.

Episode ``i`` is a :class:`~prevlane.envs.LaneKeepingEnv` of the same configuration whose scene
is left out (no highway-env road, vehicles or drawing) and whose closed loop is row ``i`` of the
batch: its road, previews, observation, reward, termination, truncation and info are those of
the single environment, and the plants of all rows advance in one call per step. With
``filter`` every action goes through the filter of that row's
:class:`~prevlane.envs.SafetyFilterWrapper` (one filter per row, as N wrapped environments,
inside the batch's loop; its info fields are added). So the vector environment equals
gymnasium's ``SyncVectorEnv`` over N such environments step for step
(``tests/envs/test_vector.py``).

Without a filter or with the ``prev`` filter, and an exact preview (no ``preview_error``, no
``input_delay``), the batch takes its vectorised path (:mod:`prevlane.batch_path`): one
compiled filter call (or one clip of the actions to ``u_max``) and one plant product for all
rows, and the observations, rewards, flags and info computed as arrays with the single
environment's formulas; only the rows being reset run one by one. Otherwise each row's
environment steps itself, as in ``SyncVectorEnv``.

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

from prevlane._validation import array_rows
from prevlane.batch_path import put_padded_row
from prevlane.envs.config import LaneKeepingConfig
from prevlane.envs.lane_keeping import LaneKeepingEnv
from prevlane.envs.wrapper import SafetyFilterWrapper
from prevlane.errors import ConfigurationError, PrevlaneRuntimeError
from prevlane.loop import BatchClosedLoop, ClosedLoop, StepRecord
from prevlane.plants.bicycle import LateralState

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
        self.row_filter: Any = None  # the wrapper's filter, inside the batch's loop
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
            self.row,
            self._yaw_rates,
            x0,
            u_max=self.u_max,
            observed=self._observed_rates,
            safety_filter=self.row_filter,
        )
        self._loop = _RowLoop(episode)  # type: ignore[assignment]
        self._follow_loop()


class _RowTables:
    """What the vectorised step reads of each row environment beyond its closed loop, as
    arrays over the rows: the curvature samples of its observation (padded to the longest
    episode), its road edges and its number of steps; :meth:`refresh` after a row resets.
    ``vectorised`` is False once a row's observed curvatures are not tabulated on the grid of
    the others (a preview error: the batch then steps its rows one by one too)."""

    def __init__(self, envs: list[_RowEnv]) -> None:
        first = envs[0]
        N = len(envs)
        self.envs = envs
        self.t0, self.dt, self.s0, self.v0 = first.t0, first.dt, first.s0, first.v0
        self.right, self.left = np.empty(N), np.empty(N)
        self.n_steps = np.empty(N, dtype=np.intp)
        self._kappa = np.zeros((N, 0))
        self._offsets: np.ndarray | None = None
        self._rows = np.arange(N)[:, None]
        self.vectorised = True
        for i in range(N):
            self.refresh(i)

    def refresh(self, i: int) -> None:
        env = self.envs[i]
        kappa = env._observed_kappa
        table = getattr(kappa, "table", None)
        if table is None or table.shape[1] != 1:
            self.vectorised = False
            return
        offsets = np.arange(0, kappa._span, kappa.ratio)
        if self._offsets is None:
            self._offsets = offsets
        elif not np.array_equal(offsets, self._offsets):
            self.vectorised = False
            return
        self._kappa = put_padded_row(self._kappa, i, table[:, 0])
        self.right[i], self.left[i] = env.road_geometry.edge_offsets
        self.n_steps[i] = env.n_steps

    def curvatures(self, k: np.ndarray) -> np.ndarray:
        """The observed curvature preview (N, N_preview + 1) of each row at its step ``k``,
        ``LaneKeepingEnv._observation``'s, 1/m."""
        return self._kappa[self._rows, k[:, None] + self._offsets]


def _merge_infos(
    env: VectorEnv,
    fields: dict[str, Any],
    running: np.ndarray,
    resets: list[tuple[int, dict[str, Any]]],
) -> dict[str, Any]:
    """The vector ``info`` that ``VectorEnv._add_info`` makes of the rows' infos in row
    order: ``fields`` (key -> an (N,) array, or one value for every row) for the rows
    ``running``, the ``resets`` ``(row, info)`` for the others. As there, each key's array
    takes the type of its first row's value (float or bool: that numpy dtype; any other
    object: an object array)."""
    N = running.shape[0]
    stepped = np.flatnonzero(running)
    infos: dict[str, Any] = {}
    if stepped.size:
        first = int(stepped[0])
        for key, values in fields.items():
            rows = values if isinstance(values, np.ndarray) else None
            value = values if rows is None else rows[first].item()
            earlier = next((info[key] for i, info in resets if key in info and i < first), value)
            if type(earlier) in (int, float, bool) or issubclass(type(earlier), np.number):
                array = np.zeros(N, dtype=type(earlier))
                array[stepped] = values if rows is None else rows[stepped]
            else:
                array = np.full(N, None, dtype=object)
                chosen = [values] * stepped.size if rows is None else rows[stepped].tolist()
                for i, item in zip(stepped.tolist(), chosen, strict=True):
                    array[i] = item
            mask = np.zeros(N, dtype=np.bool_)
            mask[stepped] = True
            infos[key], infos[f"_{key}"] = array, mask
    for i, info in resets:
        infos = env._add_info(infos, info, i)
    return infos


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
        for env in self.envs[1:]:  # one model: the batch's filters are built on it
            env.system, env.stepper = first.system, first.stepper
        self.wrappers = (
            None
            if filter is None
            else [SafetyFilterWrapper(env, filter, **(filter_options or {})) for env in self.envs]
        )
        if self.wrappers is not None:
            for env, wrapper in zip(self.envs, self.wrappers, strict=True):
                env.row_filter = wrapper.safety_filter
        self.batch = BatchClosedLoop(
            first.stepper,
            [env._yaw_rates for env in self.envs],
            np.zeros((num_envs, first.system.n_states)),
            u_max=first.u_max,
            source="the policy",
            input_delay=first.input_delay,
            observed=[env._observed_rates for env in self.envs],
            safety_filters=[env.row_filter for env in self.envs],
        )
        for i, env in enumerate(self.envs):
            env.batch, env.row = self.batch, i
            env._loop = _RowLoop(self.batch.episodes[i])  # type: ignore[assignment]
        self.single_observation_space = first.observation_space
        self.single_action_space = first.action_space
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._autoreset = np.zeros(num_envs, dtype=np.bool_)
        self._rows = _RowTables(self.envs)
        self._rows_behind = False  # the row environments lag the batch (vectorised steps)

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
            self._rows.refresh(i)
            observations.append(obs)
            infos = self._add_info(infos, info, i)
        self._autoreset[:] = False
        self._rows_behind = False
        return np.stack(observations), infos

    def step(
        self, actions: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """One control period of every episode that is running; an episode that ended at the
        previous step is reset instead (NEXT_STEP autoreset)."""
        N = self.num_envs
        given = array_rows("actions", actions, N, 1, f"the {N} steering angles (rad)")
        running = ~self._autoreset
        if self._rows.vectorised and self.batch.vectorised:
            return self._step_vectorised(given, running)
        if self._rows_behind:
            self._rows_catch_up()
        records = self.batch.step(given, active=running)
        observations = np.empty((N, *self.single_observation_space.shape))
        rewards = np.zeros(N)
        terminations = np.zeros(N, dtype=np.bool_)
        truncations = np.zeros(N, dtype=np.bool_)
        infos: dict[str, Any] = {}
        for i, env in enumerate(self.envs):
            if running[i]:
                record = records[i]
                env._loop.record = record
                obs, reward, terminated, truncated, info = env.step(record.u)
                if self.wrappers is not None:
                    wrapper = self.wrappers[i]
                    wrapper.last_result = record.result
                    wrapper._fields = wrapper._filter_fields(record.result)
                    info = {**info, **wrapper._fields}
                rewards[i] = reward
                terminations[i], truncations[i] = terminated, truncated
            else:
                obs, info = self._steppers[i].reset()
                self._rows.refresh(i)
            observations[i] = obs
            infos = self._add_info(infos, info, i)
        self._autoreset = terminations | truncations
        return observations, rewards, terminations, truncations, infos

    def _step_vectorised(
        self, given: np.ndarray, running: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """:meth:`step` on the batch's vectorised path (:meth:`BatchClosedLoop.step_arrays`):
        the observations, rewards, flags and info of the rows stepped computed for all of them
        at once, with the single environment's formulas (:meth:`LaneKeepingEnv.step`, the
        wrapper's fields); the rows that ended at the previous step are reset one by one."""
        step = self.batch.step_arrays(given, active=running)
        self._rows_behind = True
        rows = self._rows
        k = np.where(running, step.k + 1, 0)
        x = step.x_next
        y = x[:, LateralState.Y]
        observations = np.concatenate((x, rows.curvatures(k)), axis=1)
        terminated = ((y < rows.right) | (y > rows.left)) & running
        truncated = ~terminated & (k >= rows.n_steps) & running
        y_max, penalty = self.envs[0].y_max, self.config.off_road_penalty
        # in Python floats, as LaneKeepingEnv.step: numpy's square of an array differs from
        # float ** 2 in the last bit for about one value in a thousand
        rewards = np.array(
            [
                (1.0 - (yi / y_max) ** 2 - (penalty if ended else 0.0)) if stepped else 0.0
                for yi, ended, stepped in zip(
                    y.tolist(), terminated.tolist(), running.tolist(), strict=True
                )
            ]
        )
        t = rows.t0 + rows.dt * k
        u = step.u_applied[:, 0]
        fields: dict[str, Any] = {
            "t": t,
            "s": rows.s0 + rows.v0 * t,
            "y": y,
            "u": u,
            "r_d": self.batch.samples(k)[:, 0],  # the preview's first sample
            "off_road": terminated,
            "crashed": False,
            "departure_warning_time": None,
        }
        if self.wrappers is not None:
            fields.update(
                {
                    "filter": self.wrappers[0].filter_name,
                    "u_legacy": step.u_legacy[:, 0],
                    "intervened": step.intervened,
                    "feasible": step.feasible,
                    "status": step.status,
                    "h_up": step.h_up,
                    "h_lo": step.h_lo,
                    "h": np.fmin(step.h_up, step.h_lo),
                    "stopping_time": step.stopping_time,
                    "filter_time": step.filter_time,
                }
            )
        resets = []
        for i in np.flatnonzero(~running).tolist():
            obs, info = self._steppers[i].reset()
            rows.refresh(i)
            observations[i] = obs
            resets.append((i, info))
        infos = _merge_infos(self, fields, running, resets)
        self._autoreset = terminated | truncated
        return observations, rewards, terminated, truncated, infos

    def _rows_catch_up(self) -> None:
        """Give each row environment its episode's state after vectorised steps."""
        self.batch.episodes  # noqa: B018 - reading them gives them the batch's state
        for i, env in enumerate(self.envs):
            if not self._autoreset[i]:
                env._follow_loop()
        self._rows_behind = False

    def close_extras(self, **kwargs: Any) -> None:
        for env in self.envs:
            env.close()


def make_vector(num_envs: int, **kwargs: Any) -> gym.vector.VectorEnv:
    """The vector entry point of ``prevlane/LaneKeeping-v0`` (:class:`LaneKeepingVectorEnv`)."""
    return LaneKeepingVectorEnv(num_envs, **kwargs)
