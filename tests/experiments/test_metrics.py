"""Metrics as pure functions of a hand-built trajectory (values computed by hand)."""

from __future__ import annotations

import numpy as np
import pytest
from prevlane.experiments.metrics import METRIC_NAMES, trajectory_metrics

from prevlane.sim import Trajectory


def _trajectory(u, u_nominal, y, h, stop, feasible, dt=0.1):
    k = len(u)
    u = np.asarray(u, float).reshape(k, 1)
    return Trajectory(
        t=dt * np.arange(k),
        x=np.zeros((k + 1, 2)),
        y=np.asarray(y, float),
        u=u,
        u_legacy=np.asarray(u_nominal, float).reshape(k, 1),
        u_nominal=np.asarray(u_nominal, float).reshape(k, 1),
        h_up=np.asarray(h, float),
        h_lo=np.full(k, 10.0),
        stopping_time=np.asarray(stop, float),
        intervened=np.zeros(k, bool),
        feasible=np.asarray(feasible, bool),
        status=np.full(k, "ok"),
        filter_time=np.full(k, 2e-5),
        d=np.zeros((k, 1)),
        dt=dt,
    )


def test_hand_computed_metrics():
    traj = _trajectory(
        u=[0.0, 0.5, 0.5, 0.0, -0.2],
        u_nominal=[0.0, 0.0, 0.5, 0.0, 0.0],
        y=[0.0, 0.3, 0.61, 0.5, -0.1],
        h=[0.6, 0.2, np.nan, 0.05, 0.4],
        stop=[0.0, 0.2, np.nan, 0.1, 0.3],
        feasible=[True, True, False, True, True],
    )
    m = trajectory_metrics(traj, y_max=0.6, safe_tol=1e-3)
    assert set(m) == set(METRIC_NAMES)
    assert m["safe"] is False and m["max_abs_y"] == pytest.approx(0.61)
    assert m["first_violation_time"] == pytest.approx(0.2)
    assert m["min_h"] == pytest.approx(0.05)
    assert m["first_intervention_time"] == pytest.approx(0.1)
    assert m["intervention_l1"] == pytest.approx((0.5 + 0.2) * 0.1)
    assert m["intervention_l2"] == pytest.approx((0.25 + 0.04) * 0.1)
    assert m["active_fraction"] == pytest.approx(2 / 5)
    assert m["intervention_toggles"] == 3  # on at 1, off at 2, on at 4
    assert m["infeasible_steps"] == 1
    assert (m["stopping_time_min"], m["stopping_time_median"], m["stopping_time_max"]) == (
        pytest.approx(0.1),
        pytest.approx(0.2),
        pytest.approx(0.3),
    )
    assert m["input_tv"] == pytest.approx(0.5 + 0.0 + 0.5 + 0.2)
    assert m["tracking_rms"] == pytest.approx(np.sqrt(np.mean(np.square(traj.y))))
    assert m["filter_us_median"] == pytest.approx(20.0)


def test_saturation_is_not_an_intervention():
    traj = _trajectory(
        u=[0.1, 0.1], u_nominal=[0.1, 0.1], y=[0, 0], h=[1, 1], stop=[0, 0], feasible=[True, True]
    )
    m = trajectory_metrics(traj, y_max=0.6)
    assert m["first_intervention_time"] is None and m["intervention_l1"] == 0.0
    assert m["safe"] is True and m["first_violation_time"] is None
