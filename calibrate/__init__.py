"""Calibration engine: SPW (Arun), Chauvenet, transformation paths, MPW (Santos et al. 2020).

Pure numpy; no I/O, CLI or Rerun imports. ``calibrate.mcs`` (Monte Carlo) is
imported directly by its users and is not re-exported here.
"""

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

__all__ = [
    "COMBINE_METHODS",
    "PATH_STRATEGIES",
    "CalibrationError",
    "combine_euler",
    "combine_quaternion",
    "combine_rotations",
    "combine_svd",
    "combine_transforms",
    "combine_translations",
    "derived_transformation",
    "derived_transformation_simple",
    "enumerate_paths",
    "full_total",
    "get_path_pair_sequences",
    "get_sensor_path_sequences",
    "iter_paths",
    "k_range",
    "k_range_eq7",
    "length_of_k",
    "path_product",
    "paths_per_length",
    "paths_per_sensor",
    "permutations_count",
    "select_paths",
]
