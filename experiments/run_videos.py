"""Side-by-side videos of a lane-keeping experiment's runs, with a poster frame.

:func:`render_comparison` puts one panel per composition (``none``, ``standard``, ``prev``,
``mpc``, ...) of a :class:`~experiments.lane_keeping.LaneKeepingExperiment` at one input bound
into one H.264 mp4 (:func:`prevlane.envs.video.record`, offscreen) and saves a PNG poster frame
beside it. Every panel is ``prevlane/LaneKeeping-v0`` on the experiment's road, speed, period,
preview and initial state, driven by its own copy of the experiment's legacy driver (drivers
with a memory must not be shared by panels stepped in lockstep), through the experiment's own
safety filter (:meth:`~experiments.lane_keeping.LaneKeepingExperiment.composition`), so a
panel shows the run the table measured.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from prevlane.errors import ConfigurationError

__all__ = ["PANEL_LABELS", "experiment_panel", "render_comparison"]

#: Panel titles of the compositions.
PANEL_LABELS = {
    "none": "LQR alone",
    "standard": "LQR + standard CBF",
    "prev": "LQR + Prev-CBF",
    "prev-ct": "LQR + Prev-CBF (continuous-time)",
    "mpc": "LQR + MPC safety filter",
    "prev-servo": "LQR + Prev-CBF (servo-aware)",
}


def _label(experiment: Any, name: str) -> str:
    label = PANEL_LABELS.get(name, name)
    if experiment.legacy_driver != "lqr":
        label = label.replace("LQR", f"driver {experiment.legacy_driver}")
    return label


def experiment_panel(
    experiment: Any,
    name: str,
    u_max: float,
    width: int,
    height: int,
    *,
    seed: int = 0,
    departure_warning: bool = False,
    scene: dict[str, Any] | None = None,
    vehicle: Any = None,
    model_margin: Any = "none",
    curve_lateral_acceleration: float | None = None,
) -> Any:
    """A :class:`prevlane.envs.video.Panel` of composition ``name`` at ``u_max`` (rad),
    ``width x height`` px, on the experiment's road, speed, period, preview, initial state and
    knowledge (curvature bound, preview error, input delay); ``departure_warning``: the
    environment computes the early departure warning at every step (a feasibility LP each),
    which the HUD shows; ``scene``: further environment config keys of the scene alone
    (``lanes``, ``traffic``), checked by the environment.

    ``vehicle``: a :class:`prevlane.plants.vehicle.VehicleModel` as the true plant (the env
    keys ``plant``, ``vehicle``, ``friction``), None: the linear plant. The panel is then the
    run of :func:`experiments.vehicle_study.run_vehicle_experiment`: its LQR and filter on the
    identified model (:meth:`~experiments.vehicle_study.VehicleScenario.safety_filter`), the
    filter's band narrowed by ``model_margin`` (``none``, ``auto`` or metres,
    :func:`~experiments.vehicle_study.parse_model_margin`), slowing for curves to
    ``curve_lateral_acceleration`` (m/s^2; None: at constant speed) with the LQR and filter
    scheduled over the speed (:meth:`~experiments.vehicle_study.VehicleScenario.controllers`;
    ``prev-servo`` reads the wheel angle of the environment's plant)."""
    import gymnasium as gym

    import prevlane.envs as penvs
    from prevlane.envs.video import Panel

    scenario = None
    if vehicle is not None:
        from prevlane.experiments.vehicle_study import parse_model_margin, vehicle_scenario

        scenario = vehicle_scenario(experiment, vehicle, curve_lateral_acceleration)
        choice = parse_model_margin(model_margin)
    config = {
        "road": experiment.road_geometry,
        "v0": experiment.v0,
        "u_max": u_max,
        "dt": experiment.dt,
        "duration": experiment.derived_duration,
        "screen_width": width,
        "screen_height": height,
        "label": _label(experiment, name),
        "preview_horizon": experiment.preview_horizon,
        "preview_step": experiment.preview_step,
        "initial_state": tuple(float(v) for v in experiment.x0),
        **experiment.knowledge.record(),
        **(scene or {}),
    }
    if departure_warning:
        config["departure_warning"] = True
    if vehicle is not None:
        config.update(plant=vehicle.model, vehicle=vehicle.vehicle, friction=vehicle.friction)
        if scenario.curve_lateral_acceleration is not None:  # slowing for curves
            config["curve_lateral_acceleration"] = scenario.curve_lateral_acceleration
            config["duration"] = scenario.timing.duration
        config["label"] += f" ({vehicle.model}, set {vehicle.vehicle}, mu {vehicle.friction:g})"
    env = gym.make(penvs.ENV_ID, render_mode="rgb_array", config=config)
    base = env.unwrapped
    if scenario is None:
        if name != "none":
            env = penvs.SafetyFilterWrapper(env, experiment.composition(name, u_max).safety_filter)
        legacy = experiment.legacy
        legacy = legacy.fresh() if hasattr(legacy, "fresh") else legacy
    else:
        if base.vehicle_model != vehicle:
            env.close()
            raise ConfigurationError(
                f"vehicle {vehicle!r} has actuator settings the environment's config keys "
                f"(plant, vehicle, friction) do not carry; the panel would show another plant",
                field="vehicle",
            )
        margin = 0.0 if name == "none" else scenario.margin(choice, u_max, name)
        safety_filter, legacy = scenario.controllers(
            name, base.system, u_max, margin, vehicle_plant=lambda: base.plant
        )
        if safety_filter is not None:
            env = penvs.SafetyFilterWrapper(env, safety_filter)

    def policy(observation):
        x, preview = base.decode(observation)
        return legacy(base.t, x, preview)

    return Panel(env, policy, reset={"seed": seed})


def panel_duration(
    experiment: Any, vehicle: Any = None, curve_lateral_acceleration: float | None = None
) -> float:
    """The duration (s) of an :func:`experiment_panel`'s episode: the experiment's, or with a
    speed profile the time the profile takes to drive the road."""
    if vehicle is None or curve_lateral_acceleration is None:
        return experiment.derived_duration
    from prevlane.experiments.vehicle_study import vehicle_scenario

    return vehicle_scenario(experiment, vehicle, curve_lateral_acceleration).timing.duration


def render_comparison(
    experiment: Any,
    names: Sequence[str],
    u_max: float,
    path: str | Path,
    *,
    fps: float = 25.0,
    size: tuple[int, int] = (1280, 480),
    progress: bool = False,
    poster_time: float | None = None,
    departure_warning: bool = False,
    vehicle: Any = None,
    model_margin: Any = "none",
    curve_lateral_acceleration: float | None = None,
) -> dict[str, Any]:
    """Render the compositions ``names`` side by side at ``u_max`` to ``path`` (.mp4) with the
    poster ``path.with_suffix(".png")`` at ``poster_time`` (s; None: the middle), with the
    early departure warning in the HUD if ``departure_warning``, on the CommonRoad ``vehicle``
    with ``model_margin`` and ``curve_lateral_acceleration`` if given (:func:`experiment_panel`);
    returns
    :func:`prevlane.envs.video.record`'s result plus ``"filters"``."""
    from prevlane.envs.video import check_mp4_path, record

    path = check_mp4_path(path)
    width, height = size
    panel_width = (width // len(names)) // 2 * 2
    panels = [
        experiment_panel(
            experiment,
            n,
            u_max,
            panel_width,
            height,
            departure_warning=departure_warning,
            vehicle=vehicle,
            model_margin=model_margin,
            curve_lateral_acceleration=curve_lateral_acceleration,
        )
        for n in names
    ]
    try:
        result = record(
            panels,
            path,
            duration=panel_duration(experiment, vehicle, curve_lateral_acceleration),
            fps=fps,
            progress=progress,
            description=f"render {path.name}",
            poster=path.with_suffix(".png"),
            poster_time=poster_time,
        )
    finally:
        for panel in panels:
            panel.env.close()
    result["filters"] = list(names)
    return result
