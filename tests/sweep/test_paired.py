"""Paired comparisons of the sweep report (experiments/sweep/paired.py) against brute force."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pandas as pd
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from prevlane.experiments.sweep import paired

KEYS = ("plant", "road", "road_seed", "v0", "u_max")


def _row(filter_, seed, u_max, first, l1, *, feasible=True, simulated=True, status="ok", **kw):
    row = {
        "plant": "lane-keeping",
        "road": "random",
        "road_seed": seed,
        "v0": 20.0,
        "u_max": u_max,
        "filter": filter_,
        "status": status,
        "max_abs_y": 0.5 if simulated else None,
        "first_intervention_time": first,
        "intervention_l1": l1,
        "intervention_l2": None if l1 is None else l1 * l1,
        "input_tv": None if l1 is None else 2.0 * l1,
        "feasible": feasible,
        "rescue_margin": kw.pop("margin", None),
    }
    row.update(kw)
    return row


def _frame() -> pd.DataFrame:
    """Three roads x two bounds x (prev, standard), with the cases the pairing must handle."""
    rows = []
    # (seed, u_max): (prev first, prev l1), (standard first, standard l1)
    data = {
        (0, 0.1): ((2.0, 0.10), (1.5, 0.30)),
        (1, 0.1): ((None, 0.0), (3.0, 0.20)),  # prev never intervened
        (2, 0.1): ((4.0, 0.05), (4.0, 0.05)),  # tie
        (0, 0.2): ((2.5, 0.02), (2.0, 0.04)),
        (1, 0.2): ((1.0, 0.50), (1.2, 0.40)),  # prev earlier and larger
        (2, 0.2): ((None, 0.0), (None, 0.0)),  # neither intervened
    }
    for (seed, u), ((fp, lp), (fs, ls)) in data.items():
        rows.append(_row("prev", seed, u, fp, lp, margin=None if fp is None else 5.0 - fp))
        rows.append(_row("standard", seed, u, fs, ls, margin=None if fs is None else 5.0 - fs))
    # a standard run without authority: infeasible, not simulated
    rows.append(_row("prev", 3, 0.1, 1.0, 0.1, margin=4.0))
    rows.append(_row("standard", 3, 0.1, None, None, feasible=False, simulated=False))
    # a failed run and a run of another road without its partner
    rows.append(_row("prev", 4, 0.1, 1.0, 0.1, status="error"))
    rows.append(_row("standard", 4, 0.1, 1.0, 0.1))
    rows.append(_row("prev", 5, 0.1, 1.0, 0.1))
    return pd.DataFrame(rows)


def _brute_pairs(frame: pd.DataFrame, a: str, b: str, column: str) -> dict[tuple, float]:
    """Differences by nested loops: rows of a and b equal in every key."""
    out = {}
    for _, ra in frame[frame["filter"] == a].iterrows():
        for _, rb in frame[frame["filter"] == b].iterrows():
            if any(ra[k] != rb[k] for k in KEYS):
                continue
            if ra["status"] != "ok" or rb["status"] != "ok":
                continue
            if column != "feasible" and (pd.isna(ra["max_abs_y"]) or pd.isna(rb["max_abs_y"])):
                continue
            va, vb = ra[column], rb[column]
            if column == "first_intervention_time":
                va = math.inf if pd.isna(va) else va
                vb = math.inf if pd.isna(vb) else vb
            if pd.isna(va) or pd.isna(vb):
                continue
            out[tuple(ra[k] for k in KEYS)] = 0.0 if va == vb else float(va) - float(vb)
    return out


@pytest.mark.parametrize("column", [m.column for m in paired.METRICS])
def test_differences_equal_brute_force(column: str) -> None:
    frame = _frame()
    got = paired.paired_differences(frame, "prev", "standard", column)
    expected = _brute_pairs(frame, "prev", "standard", column)
    got_map = {tuple(r[k] for k in KEYS): r["diff"] for _, r in got.iterrows()}
    assert got_map.keys() == expected.keys()
    for key, value in expected.items():
        assert got_map[key] == value, key


def test_pairing_cases() -> None:
    frame = _frame()
    first = paired.paired_differences(frame, "prev", "standard", "first_intervention_time")
    by_seed = {(r["road_seed"], r["u_max"]): r["diff"] for _, r in first.iterrows()}
    assert by_seed[(1, 0.1)] == math.inf  # prev never intervened: later
    assert by_seed[(2, 0.2)] == 0.0  # neither: a tie
    assert (3, 0.1) not in by_seed  # standard not simulated
    assert (4, 0.1) not in by_seed and (5, 0.1) not in by_seed  # failed / no partner
    feasible = paired.paired_differences(frame, "prev", "standard", "feasible")
    seeds = {(r["road_seed"], r["u_max"]): r["diff"] for _, r in feasible.iterrows()}
    assert seeds[(3, 0.1)] == 1.0  # feasible prev against the standard without authority


def test_duplicate_runs_are_rejected() -> None:
    frame = pd.concat([_frame(), _frame().iloc[[0]]])
    with pytest.raises(ValueError, match="not told apart"):
        paired.paired_differences(frame, "prev", "standard", "intervention_l1")


def _neither(frame: pd.DataFrame, key: tuple) -> bool:
    """Neither filter of the pair ``key`` intervened (no first intervention time)."""
    rows = frame[np.all([frame[k] == v for k, v in zip(KEYS, key, strict=True)], axis=0)]
    rows = rows[rows["filter"].isin(["prev", "standard"])]
    return bool(rows["first_intervention_time"].isna().all())


def _binom_p(k: int, n: int) -> float:
    """Two-sided exact binomial p-value at 1/2 (symmetric: twice the smaller tail)."""
    tail = sum(math.comb(n, i) for i in range(0, min(k, n - k) + 1)) / 2**n
    return min(1.0, 2.0 * tail)


def test_table_equals_brute_force() -> None:
    frame = _frame()
    table = paired.paired_table(frame)
    assert set(zip(table["first"], table["second"], strict=True)) == {("prev", "standard")}
    for metric in paired.METRICS:
        for u in (0.1, 0.2):
            row = table[(table["metric"] == metric.column) & (table["u_max"] == u)].iloc[0]
            pairs = _brute_pairs(frame, "prev", "standard", metric.column)
            neither = {k for k in pairs if k[-1] == u and _neither(frame, k)}
            if metric.column == "feasible":
                neither = set()
            d = np.array([v for k, v in pairs.items() if k[-1] == u and k not in neither])
            assert row["n_neither"] == len(neither)
            sign = 1.0 if metric.larger_is_better else -1.0
            better = int(np.sum(sign * d > metric.tie_atol))
            worse = int(np.sum(sign * d < -metric.tie_atol))
            finite = d[np.isfinite(d)]
            assert row["n_pairs"] == d.size and row["n_finite"] == finite.size
            assert (row["n_better"], row["n_worse"]) == (better, worse)
            assert row["n_ties"] == d.size - better - worse
            assert row["median"] == pytest.approx(np.median(finite), abs=0.0)
            if better + worse:
                assert row["better_fraction"] == better / (better + worse)
                assert row["p_value"] == pytest.approx(_binom_p(better, better + worse), 1e-12)
            else:
                assert math.isnan(row["p_value"])


def test_first_intervention_sign_test_counts_never_as_later() -> None:
    table = paired.paired_table(_frame())
    row = table[(table["metric"] == "first_intervention_time") & (table["u_max"] == 0.1)].iloc[0]
    # seeds 0 (2.0 vs 1.5) and 1 (never vs 3.0) later, seed 2 tied; seed 3 not simulated
    assert (row["n_better"], row["n_worse"], row["n_ties"]) == (2, 0, 1)
    assert row["n_finite"] == 2 and row["median"] == pytest.approx(0.25)


def test_bootstrap_of_three_is_their_range() -> None:
    # The bootstrap median of 3 values is the smallest with probability 7/27 and the largest
    # with 7/27, so the 2.5 % and 97.5 % percentiles are the extremes.
    s = paired.paired_stats([0.3, -1.0, 2.0], True, seed=3)
    assert (s.ci_low, s.ci_high) == (-1.0, 2.0) and s.median == 0.3


def test_bootstrap_is_seeded_and_handles_small_samples() -> None:
    d = np.random.default_rng(1).normal(size=40)
    a, b = paired.paired_stats(d, False, seed=7), paired.paired_stats(d, False, seed=7)
    assert a == b
    assert math.isnan(paired.paired_stats([1.0], True).ci_low)
    constant = paired.paired_stats([0.5, 0.5, 0.5], True)
    assert (constant.ci_low, constant.ci_high) == (0.5, 0.5)
    empty = paired.paired_stats([], True)
    assert empty.n_pairs == 0 and math.isnan(empty.median) and math.isnan(empty.p_value)


@settings(max_examples=60, deadline=None)
@given(
    st.lists(
        st.one_of(st.floats(-5, 5, allow_nan=False), st.sampled_from([math.inf, -math.inf, 0.0])),
        min_size=0,
        max_size=25,
    ),
    st.booleans(),
)
@example(values=[0.0, 3.4772103457772175e-307], larger=False)  # interpolation rounds past max
def test_stats_invariants(values: list[float], larger: bool) -> None:
    s = paired.paired_stats(values, larger, 1e-9, seed=0, n_resamples=200)
    d = np.array(values, dtype=float)
    assert s.n_better + s.n_worse + s.n_ties == s.n_pairs == d.size
    finite = d[np.isfinite(d)]
    assert s.n_finite == finite.size
    if finite.size >= 2:
        assert finite.min() <= s.ci_low <= s.ci_high <= finite.max()
    flipped = paired.paired_stats(values, not larger, 1e-9, seed=0, n_resamples=200)
    assert (flipped.n_better, flipped.n_worse) == (s.n_worse, s.n_better)
    if s.n_better + s.n_worse:
        assert s.p_value == pytest.approx(_binom_p(s.n_better, s.n_better + s.n_worse), 1e-9)


def test_margin_table_equals_brute_force() -> None:
    frame = _frame()
    table = paired.margin_table(frame)
    for _, row in table.iterrows():
        sel = frame[
            (frame["filter"] == row["filter"])
            & (frame["u_max"] == row["u_max"])
            & (frame["status"] == "ok")
            & frame["max_abs_y"].notna()
            & frame["rescue_margin"].notna()
        ]
        margin = sel["rescue_margin"].to_numpy(dtype=float)
        assert row["runs"] == margin.size
        assert row["median"] == np.median(margin)
        assert row["nonnegative_fraction"] == np.mean(margin >= 0)


def test_only_present_pairs() -> None:
    frame = _frame()
    assert paired.present_pairs(frame) == [("prev", "standard")]
    with_mpc = pd.concat([frame, frame[frame["filter"] == "prev"].assign(filter="mpc")])
    assert paired.present_pairs(with_mpc) == list(paired.FILTER_PAIRS)
    table = paired.paired_table(with_mpc)
    mpc = table[(table["first"] == "prev") & (table["second"] == "mpc")]
    # mpc is a copy of prev here: every pair ties
    assert (mpc["n_better"] == 0).all() and (mpc["n_worse"] == 0).all()


def test_figure_is_written(tmp_path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.image as mpimg

    metric = paired.METRIC_BY_COLUMN["first_intervention_time"]
    path = paired.paired_figure(_frame(), metric, tmp_path / "paired_first.png")
    image = mpimg.imread(path)[..., :3]
    assert image.std() > 0.01 and (image < 0.5).any()
    assert paired.paired_figure(_frame().assign(filter="prev"), metric, tmp_path / "x.png") is None


def test_pair_columns_keep_roads_apart() -> None:
    frame = _frame()
    keys = paired.pair_columns(frame)
    assert set(KEYS) <= set(keys) and "filter" not in keys
    # every combination of keys that differs in one column gives no pair
    base = frame.iloc[[0, 1]].copy()
    for column, other in itertools.product(["road_seed", "v0", "u_max"], [99]):
        moved = base.copy()
        moved.loc[moved["filter"] == "standard", column] = other
        assert paired.paired_differences(moved, "prev", "standard", "intervention_l1").empty


def test_run_ids_are_carried_not_compared() -> None:
    frame = _frame()
    frame["run_id"] = [f"id{i}" for i in range(len(frame))]
    pairs = paired.paired_differences(frame, "prev", "standard", "intervention_l1")
    without = paired.paired_differences(
        frame.drop(columns="run_id"), "prev", "standard", "intervention_l1"
    )
    assert len(pairs) == len(without) > 0
    for _, row in pairs.iterrows():
        a = frame[frame["run_id"] == row["run_id_a"]].iloc[0]
        b = frame[frame["run_id"] == row["run_id_b"]].iloc[0]
        assert (a["filter"], b["filter"]) == ("prev", "standard")
        assert a["road_seed"] == b["road_seed"] == row["road_seed"] and a["u_max"] == b["u_max"]
