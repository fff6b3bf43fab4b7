"""The runs of an experiment, one record each (the loop of ``run`` of the lane-keeping and the
exoskeleton experiments)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from prevlane.sim import Trajectory

#: ``run_one(name, u_max) -> (record, trajectory or None)``.
RunOne = Callable[[str, float], tuple[dict[str, Any], Trajectory | None]]


def run_pairs(
    pairs: Sequence[tuple[float, str]],
    run_one: RunOne,
    progress: Callable[[int, int], None] | None = None,
    on_record: Callable[[dict[str, Any]], None] | None = None,
) -> tuple[list[dict[str, Any]], dict[tuple[str, float], Trajectory]]:
    """``run_one(name, u_max)`` for every ``(u_max, name)`` of ``pairs``, in order: the records
    and the trajectories by ``(name, u_max)`` (none for a run that was not simulated).
    ``on_record(record)`` and ``progress(done, total)`` are called after each run."""
    records, trajectories = [], {}
    for i, (u_max, name) in enumerate(pairs):
        record, traj = run_one(name, u_max)
        records.append(record)
        if traj is not None:
            trajectories[(name, u_max)] = traj
        if on_record is not None:
            on_record(record)
        if progress is not None:
            progress(i + 1, len(pairs))
    return records, trajectories
