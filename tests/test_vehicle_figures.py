"""The vehicle study's figures: the excess-against-lateral-acceleration scatter holds exactly the
records' values, and ``python -m prevlane.experiments.vehicle_study --figures`` writes them."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
import pytest
from prevlane.experiments.vehicle_figures import EXCESS_FLOOR, excess_figure
from prevlane.experiments.vehicle_study import main


def _record(name: str, a: float, excess: float | None, margin: str = "none") -> dict:
    return {
        "plant_model": "st",
        "v0": 30.0,
        "u_max": 0.18,
        "filter": name,
        "max_lateral_acceleration": a,
        "worst_excess": excess,
        "violations": None if excess is None else int(excess > 0),
        "friction_limit": 10.3,
        "model_margin_choice": margin,
    }


def test_the_scatter_is_the_records() -> None:
    records = [
        _record("prev", 4.0, 2e-5),
        _record("prev", 3.0, 0.0),
        _record("prev", 5.0, 1e-3, "auto"),
        _record("standard", 6.0, 0.0),
        _record("standard", 6.5, None),  # refused: left out, counted
    ]
    fig = excess_figure(records)
    (ax,) = fig.axes
    points = {c.get_label(): np.asarray(c.get_offsets()) for c in ax.collections if c.get_label()}
    plt.close(fig)
    assert set(points) == {
        "Prev-CBF (1/2 leave)",
        "Prev-CBF, margin auto (1/1 leave)",
        "standard CBF (0/1 leave)",
    }
    np.testing.assert_array_equal(
        points["Prev-CBF (1/2 leave)"], [[4.0, 2e-5], [3.0, EXCESS_FLOOR]]
    )
    np.testing.assert_array_equal(points["Prev-CBF, margin auto (1/1 leave)"], [[5.0, 1e-3]])
    assert "1 runs not made" in ax.get_title()
    with pytest.raises(ValueError, match="nothing to draw"):
        excess_figure([_record("prev", 1.0, None)])


@pytest.mark.filterwarnings("ignore::prevlane.experiments.vehicle_study.FrictionLimitWarning")
def test_the_study_writes_its_figures(tmp_path, capsys) -> None:
    import matplotlib.image as mpimg

    argv = ["--seeds", "1", "--v0", "25", "--u-max", "0.5", "--friction", "1.0"]
    argv += ["--filters", "prev", "--curve-lateral-acceleration", "3", "--figures", str(tmp_path)]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    for name in ("vehicle_excess.png", "vehicle_speed_profile.png"):
        path = tmp_path / name
        assert f"figure: {path}" in printed
        image = mpimg.imread(path)
        assert image.ndim == 3 and image.shape[0] > 100
