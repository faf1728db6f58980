"""Calibration engine: SPW (Arun), Chauvenet, transformation paths, MPW (Santos et al. 2020).

Pure numpy; no I/O, CLI or Rerun imports. ``calibrate.mcs`` (Monte Carlo) is
imported directly by its users and is not re-exported here.
"""

from calibrate.allpaths import all_paths_sums, combine_all_paths, length_weight_vector
from calibrate.combine import (
    COMBINE_METHODS,
    combine_euler,
    combine_quaternion,
    combine_rotations,
    combine_svd,
    combine_transforms,
    combine_translations,
)
from calibrate.errors import CalibrationError
from calibrate.mpw import MpwEstimate, mpw_estimates
from calibrate.paths import (
    PATH_STRATEGIES,
    derived_transformation,
    derived_transformation_simple,
    enumerate_paths,
    full_total,
    get_path_pair_sequences,
    get_sensor_path_sequences,
    iter_paths,
    k_range,
    k_range_eq7,
    length_of_k,
    path_product,
    paths_per_length,
    paths_per_sensor,
    permutations_count,
    select_paths,
)
from calibrate.rig_calibration import (
    METHODS,
    PAIRWISE_MODES,
    REFINE_RULES,
    PairResult,
    ResidualStats,
    RigCalibration,
    SensorCalibration,
    SkippedPair,
    Table7,
    calibrate_rig,
)
from calibrate.spw import (
    ChauvenetResult,
    PairwiseFit,
    chauvenet_outliers,
    fit_pairwise,
    point_distances_m,
    relative_errors,
    spw_chauvenet,
)
from calibrate.synthetic import lissajous_m, simulate_tracks
from calibrate.tracks import ASSOCIATION_MODES, CentreTrack, associate

__all__ = [
    "ASSOCIATION_MODES",
    "COMBINE_METHODS",
    "METHODS",
    "PAIRWISE_MODES",
    "PATH_STRATEGIES",
    "REFINE_RULES",
    "CalibrationError",
    "CentreTrack",
    "ChauvenetResult",
    "MpwEstimate",
    "PairResult",
    "PairwiseFit",
    "ResidualStats",
    "RigCalibration",
    "SensorCalibration",
    "SkippedPair",
    "Table7",
    "all_paths_sums",
    "associate",
    "calibrate_rig",
    "chauvenet_outliers",
    "combine_all_paths",
    "combine_euler",
    "combine_quaternion",
    "combine_rotations",
    "combine_svd",
    "combine_transforms",
    "combine_translations",
    "derived_transformation",
    "derived_transformation_simple",
    "enumerate_paths",
    "fit_pairwise",
    "full_total",
    "get_path_pair_sequences",
    "get_sensor_path_sequences",
    "iter_paths",
    "k_range",
    "k_range_eq7",
    "length_of_k",
    "length_weight_vector",
    "lissajous_m",
    "mpw_estimates",
    "path_product",
    "paths_per_length",
    "paths_per_sensor",
    "permutations_count",
    "point_distances_m",
    "relative_errors",
    "select_paths",
    "simulate_tracks",
    "spw_chauvenet",
]
