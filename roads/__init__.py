"""Road geometry for lane keeping: curvature profiles, roads, generators, files and previews.

numpy/scipy only. A road is a reference line given by a piecewise-linear curvature profile
``kappa(s)`` and a start pose; it continues straight past both ends.

>>> from roads import make_road, curvature_preview
>>> from prevlane.preview import PreviewGrid
>>> road = make_road("random", seed=1, length=2000.0)
>>> preview = curvature_preview(road, s_ego=100.0, v0=20.0, grid=PreviewGrid.uniform(2.0, 0.1))
"""

from prevlane.roads.errors import (
    ProfileError,
    RoadError,
    RoadFileError,
    RoadParameterError,
    UnknownGeneratorError,
    UnknownParameterError,
)
from prevlane.roads.generators import (
    DEFAULT_E_MAX,
    DEFAULT_F_MAX,
    DEFAULT_J_MAX,
    GRAVITY,
    ROAD_GENERATORS,
    arc,
    make_road,
    max_curvature_rate,
    min_radius,
    random_road,
    s_curve,
    straight,
)
from prevlane.roads.geometry import Road
from prevlane.roads.io import ROAD_FILE_KEYS, load_road, road_from_dict, road_to_dict, save_road
from prevlane.roads.preview import RoadCurvatureSignal, curvature_preview, curvature_preview_values
from prevlane.roads.profile import CurvatureProfile
from prevlane.roads.source import RoadSource

__all__ = [
    "DEFAULT_E_MAX",
    "DEFAULT_F_MAX",
    "DEFAULT_J_MAX",
    "GRAVITY",
    "ROAD_FILE_KEYS",
    "ROAD_GENERATORS",
    "CurvatureProfile",
    "ProfileError",
    "Road",
    "RoadError",
    "RoadFileError",
    "RoadParameterError",
    "RoadSource",
    "UnknownGeneratorError",
    "UnknownParameterError",
    "arc",
    "curvature_preview",
    "curvature_preview_values",
    "RoadCurvatureSignal",
    "load_road",
    "make_road",
    "max_curvature_rate",
    "min_radius",
    "random_road",
    "road_from_dict",
    "road_to_dict",
    "s_curve",
    "save_road",
    "straight",
]
