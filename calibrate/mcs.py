"""Monte Carlo simulation (MCS) of uncertainty propagation along transformation paths.

Santos et al., Sensors 2020, section 4. Nominal poses ``⁰T_n`` of the sensors
relative to the reference (sensor 0) are perturbed with the noise model of
eq. 21,

    ⁰T_n^Δ = Trans(t_n + Δt) · RPY(φ_n + Δφ, θ_n + Δθ, ψ_n + Δψ),

and multiplied along every chosen path from the reference to the target
(eq. 19). Pairwise transforms between two non-reference sensors do not exist
in the simulation, so they are derived as ``ⁱT_j^Δ = (⁰T_i^Δ)⁻¹ · ⁰T_j^Δ``
from *independent copies* of the base transforms (the paper's renamed terms
``Δφ_n32, …``): path ⁰T₃·³T₂·²T₁ depends on 5 · 6 = 30 noise sources.

Three ways of drawing the noise (``sharing``):

* ``"independent"`` (the paper): every occurrence of a base transform, in every
  path, has its own draw; the paths are independent random variables, which is
  what eq. 22 assumes.
* ``"shared"``: each pairwise transform ``ⁱT_j`` (i < j) is drawn once per
  sample (still from independent copies of the base transforms) and reused,
  inverted where a path runs ``j → i``, by every path through that pair.
  Paths are then correlated and eq. 22 is optimistic.
* ``"pairwise"`` (what a real calibration sees): every pairwise transform
  ``ⁱT_j`` (i < j) is measured once, with eq. 21 noise on its own nominal
  ``{x, y, z, φ, θ, ψ}``, and reused by every path through that pair.

Per path and input uncertainty the simulation reports the mean and standard
deviation of the six variables ``(φ, θ, ψ, t_x, t_y, t_z)`` of eq. 11 (Tables 2
and 3), σ_M of eq. 22 and the gain G_σ of eq. 23 (Tables 4–6), and in addition
the gain *measured* by combining the K sampled paths of each sample with
:func:`calibrate.combine.combine_svd` and :func:`calibrate.combine.combine_euler`
(translations: :func:`calibrate.combine.combine_translations`) and taking the
standard deviation of the combined result.

Units: metres and radians everywhere (degrees only in names ending ``_deg``).
Variables are ordered as in the paper's tables: ``VARIABLES``.

Speed (issue #4): by default the chunks run through a structure-of-arrays
fast path (:func:`_sample_fast`: float32 trigonometry of the half noise
angles only, float64 angle addition and products on contiguous blocks in a
preallocated workspace; :func:`calibrate.combine.combine_svd_polar` for the
measured SVD combine). ``run_mcs(..., reference=True)`` runs the original
all-float64 code on the same draws; the tests hold the two to < 10⁻³ Monte
Carlo standard errors. Benchmarks: ``bench/mcs_table4.py``, ``docs/mcs.md``.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from ballcal.calibrate.combine import (
    combine_euler,
    combine_svd,
    combine_svd_polar,
    combine_translations,
    euler_mean_angles,
)
from ballcal.calibrate.errors import CalibrationError
from ballcal.calibrate.paths import enumerate_paths
from ballcal.calibrate.transforms import from_xyz_rpy, invert, rpy_angles, rpy_matrix, to_xyz_rpy
from ballcal.schemas._compat import StrEnum

Array = npt.NDArray[np.float64]
PathT = tuple[int, ...]

VARIABLES: tuple[str, ...] = ("phi", "theta", "psi", "tx", "ty", "tz")
"""The six posture variables, in the order of the paper's tables (angles in rad, t in m)."""

N_ANGLES = 3

PAPER_SIGMAS: tuple[float, ...] = (
    0.01,
    0.02,
    0.05,
    0.1,
    0.15,
    0.2,
    0.25,
    0.3,
    0.35,
    0.4,
    0.45,
    0.5,
)
"""Section 4's 12 input uncertainties: the same number in rad for angles and m for translations."""

ATLASCAR2_TZ3_EQ17_M = 0.50
ATLASCAR2_TZ3_EQ18_M = 0.05


def atlascar2_poses(tz3_m: float = ATLASCAR2_TZ3_EQ18_M) -> Array:
    """(3, 6) eq. 17 poses ``(x_m, y_m, z_m, φ_rad, θ_rad, ψ_rad)`` of F1, F2, F3 w.r.t. F0.

    Eq. 17 gives ⁰T₃ t_z = 0.50 m, eq. 18's matrix 0.05 m; ``tz3_m`` picks one.
    The default is 0.05 m: only with it does Table 2's t_z mean of path
    ⁰T₃·³T₁ (0.24 m) come out below the nominal 0.25 m (the bias is
    ∝ (t_z3 − t_z1)), and Table 3's t_x/t_y spreads fit it better; the evidence
    is in ``docs/mcs.md``.
    """
    deg = math.pi / 180.0
    return np.array(
        [
            [-0.05, -1.0, 0.25, 35.0 * deg, 0.0, 0.0],
            [-0.05, 1.0, 0.25, -35.0 * deg, 0.0, 0.0],
            [-0.02, 0.0, tz3_m, 0.0, 0.0, 0.0],
        ],
        dtype=np.float64,
    )


class Pdf(StrEnum):
    """Probability density of every input noise term (all zero mean).

    ``gaussian``: N(0, σ²). ``uniform``: U(−√3σ, √3σ), so σ is its standard
    deviation, as section 4 defines the input uncertainty. ``uniform-width``:
    U(−σ/2, σ/2) (standard deviation σ/√12): the reading of σ as the width of
    the interval, under which the paper's Table 6 reproduces (``docs/mcs.md``).
    """

    GAUSSIAN = "gaussian"
    UNIFORM = "uniform"
    UNIFORM_WIDTH = "uniform-width"


class Sharing(StrEnum):
    """How noise draws are shared between paths; see the module docstring.

    ``independent`` and ``shared`` derive ``ⁱT_j`` (i, j ≠ 0) from two noisy
    base copies as the paper does; ``pairwise`` instead draws every pairwise
    transform once with its own eq. 21 noise on its own ``{x, y, z, φ, θ, ψ}``
    and reuses it in every path, as a real calibration measures each pair once.
    """

    INDEPENDENT = "independent"
    SHARED = "shared"
    PAIRWISE = "pairwise"


DEFAULT_SAMPLES = 100_000
CHUNK_SAMPLES = 2048
"""Samples simulated at once (bounds memory; results depend on it only through the RNG order)."""


# --------------------------------------------------------------------------- results


@dataclass(frozen=True)
class McsRow:
    """Result for one input uncertainty. K = number of paths; arrays over ``VARIABLES``.

    ``mean``/``std``: (K, 6) per-path mean and standard deviation (ddof = 1) of
    the six variables (rad, m). ``overall_mean``: (6,) mean of the path means
    (Table 2's last column). ``sigma_eq22``: (6,) σ_M of eq. 22.
    ``gain_pct``: (6,) G_σ of eq. 23 in percent, σ_I = ``sigma_rad`` for the
    angles and ``sigma_m`` for translations. ``std_svd``/``std_euler``: (6,)
    standard deviation of the per-sample combination (SVD or Euler-mean
    rotation; translations are the arithmetic mean in both), and
    ``gain_svd_pct``/``gain_euler_pct`` the gains measured from them.
    ``mean_svd``: (6,) mean of the SVD-combined result.
    """

    pdf: Pdf
    sigma_rad: float
    sigma_m: float
    n_samples: int
    mean: Array
    std: Array
    overall_mean: Array
    sigma_eq22: Array
    gain_pct: Array
    mean_svd: Array
    std_svd: Array
    std_euler: Array
    gain_svd_pct: Array
    gain_euler_pct: Array

    @property
    def sigma_input(self) -> Array:
        """(6,) σ_I of every variable: ``sigma_rad`` for angles, ``sigma_m`` for translations."""
        return np.array([self.sigma_rad] * N_ANGLES + [self.sigma_m] * N_ANGLES)


@dataclass(frozen=True)
class McsResult:
    """All rows of one simulation plus its set-up.

    ``truth``: (6,) nominal ``(φ, θ, ψ, t_x, t_y, t_z)`` of ``⁰T_target``;
    ``paths``: the K paths in the paper's k order.
    """

    target: int
    n_sensors: int
    paths: tuple[PathT, ...]
    truth: Array
    pdf: Pdf
    sharing: Sharing
    seed: int
    rows: tuple[McsRow, ...] = field(default_factory=tuple)


# --------------------------------------------------------------------------- validation


def check_poses(poses_xyz_rpy: npt.ArrayLike) -> Array:
    """Validate (N−1, 6) poses ``(x_m, y_m, z_m, φ_rad, θ_rad, ψ_rad)`` of sensors 1..N−1."""
    p = np.asarray(poses_xyz_rpy, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 6:
        raise CalibrationError(
            f"MCS poses: expected an (N-1, 6) array of x_m, y_m, z_m, phi, theta, psi "
            f"per non-reference sensor, got shape {p.shape}"
        )
    if p.shape[0] < 2:
        raise CalibrationError(
            f"MCS poses: expected at least 3 sensors (the reference plus 2), got {p.shape[0] + 1}"
        )
    if not np.all(np.isfinite(p)):
        raise CalibrationError("MCS poses: expected finite numbers, got NaN or inf")
    return p


def check_sigmas(
    sigmas_rad: Sequence[float], sigmas_m: Sequence[float]
) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Validate paired input uncertainties (rad, m): same length, finite and > 0."""
    rad = tuple(float(s) for s in sigmas_rad)
    met = tuple(float(s) for s in sigmas_m)
    if not rad:
        raise CalibrationError("MCS: expected at least one input uncertainty, got none")
    if len(rad) != len(met):
        raise CalibrationError(
            f"MCS: expected as many angle sigmas as translation sigmas, "
            f"got {len(rad)} and {len(met)}"
        )
    for name, values in (("sigma_rad", rad), ("sigma_m", met)):
        for v in values:
            if not math.isfinite(v) or v <= 0.0:
                raise CalibrationError(
                    f"MCS: {name} must be a positive finite number (eq. 23 divides by it), got {v}"
                )
    return rad, met


# --------------------------------------------------------------------------- sampling plan


@dataclass(frozen=True)
class _Plan:
    """Which noisy base draws ("slots") build which pairwise transform of which path.

    ``slot_key[s] = (i, j)``: slot s is a noisy copy of the nominal ⁱT_j
    (i = 0: a base transform ⁰T_j).
    ``edges[e] = (slot_a, slot_b)``: pairwise transform ``inv(slot_a) · slot_b``
    (slot_a = −1 means the reference: just slot_b). ``path_edges[k]``: for path
    k, the sequence of ``(edge, inverted)``.
    """

    slot_key: tuple[tuple[int, int], ...]
    edges: tuple[tuple[int, int], ...]
    path_edges: tuple[tuple[tuple[int, bool], ...], ...]


def _make_plan(paths: Sequence[PathT], sharing: Sharing) -> _Plan:
    slot_key: list[tuple[int, int]] = []
    edges: list[tuple[int, int]] = []
    shared: dict[tuple[int, int], int] = {}

    def new_edge(a: int, b: int) -> int:
        slot_a = -1
        if sharing is Sharing.PAIRWISE:
            slot_key.append((a, b))
        else:
            if a != 0:
                slot_a = len(slot_key)
                slot_key.append((0, a))
            slot_key.append((0, b))
        edges.append((slot_a, len(slot_key) - 1))
        return len(edges) - 1

    path_edges: list[tuple[tuple[int, bool], ...]] = []
    for path in paths:
        seq: list[tuple[int, bool]] = []
        for a, b in itertools.pairwise(path):
            if b == 0:
                raise CalibrationError(f"MCS path {path}: the reference may only start a path")
            if sharing is Sharing.INDEPENDENT:
                seq.append((new_edge(a, b), False))
                continue
            key = (min(a, b), max(a, b))
            if key not in shared:
                shared[key] = new_edge(*key)
            seq.append((shared[key], key != (a, b)))
        path_edges.append(tuple(seq))
    return _Plan(tuple(slot_key), tuple(edges), tuple(path_edges))


def _standard_noise(rng: np.random.Generator, pdf: Pdf, shape: tuple[int, ...]) -> Array:
    """Zero-mean noise; unit standard deviation except ``uniform-width`` (unit width)."""
    if pdf is Pdf.GAUSSIAN:
        return rng.standard_normal(shape)
    if pdf is Pdf.UNIFORM:
        half = math.sqrt(3.0)
        return rng.uniform(-half, half, shape)
    return rng.uniform(-0.5, 0.5, shape)


def _compose(r1: Array, t1: Array, r2: Array, t2: Array) -> tuple[Array, Array]:
    """(R1, t1)·(R2, t2) = (R1 R2, R1 t2 + t1); shapes (C, 3, 3) and (C, 3)."""
    return r1 @ r2, (r1 @ t2[..., None])[..., 0] + t1


def _inverse(r: Array, t: Array) -> tuple[Array, Array]:
    """(R, t)⁻¹ = (Rᵀ, −Rᵀ t)."""
    r_t = np.swapaxes(r, -1, -2)
    return r_t, -(r_t @ t[..., None])[..., 0]


def _nominal(poses: Array, i: int, j: int) -> Array:
    """(6,) nominal ``{x, y, z, φ, θ, ψ}`` of ⁱT_j = (⁰T_i)⁻¹ · ⁰T_j (sensor 0 = reference)."""
    if i == 0:
        return np.asarray(poses[j - 1], dtype=np.float64)
    i_from_j = invert(from_xyz_rpy(*poses[i - 1])) @ from_xyz_rpy(*poses[j - 1])
    return np.asarray(to_xyz_rpy(i_from_j), dtype=np.float64)


def sample_paths(
    poses_xyz_rpy: npt.ArrayLike,
    paths: Sequence[PathT],
    sigma_rad: float,
    sigma_m: float,
    standard_noise: Array,
    sharing: Sharing = Sharing.INDEPENDENT,
    *,
    reference: bool = False,
) -> tuple[Array, Array]:
    """Noisy path products for one chunk of samples.

    ``poses_xyz_rpy``: (N−1, 6) nominal poses of sensors 1..N−1 (m, rad).
    ``standard_noise``: (n_slots, C, 6) zero-mean draws in the order
    ``(Δx, Δy, Δz, Δφ, Δθ, Δψ)``, scaled here by ``sigma_m`` / ``sigma_rad``
    (``n_slots`` = :func:`n_noise_slots`). Returns rotations (C, K, 3, 3) and
    translations (C, K, 3) in metres of the K path products ⁰T_target^k.
    The fast path (:func:`_sample_fast`, float32 trigonometry of the noise
    angles only) is the default; ``reference=True`` is the all-float64 one.
    """
    poses = np.asarray(poses_xyz_rpy, dtype=np.float64)
    plan = _make_plan(paths, sharing)
    n_slots = len(plan.slot_key)
    if standard_noise.shape[0] != n_slots or standard_noise.shape[-1] != 6:
        raise CalibrationError(
            f"MCS: expected noise of shape ({n_slots}, C, 6), got {standard_noise.shape}"
        )
    nominal = _plan_nominal(plan, poses)
    z = np.ascontiguousarray(np.moveaxis(standard_noise, -1, 0))
    if reference:
        return _sample(plan, nominal, sigma_rad, sigma_m, z)
    fp = _compile_plan(plan, nominal)
    z = z[:, fp.slot_order]
    ws = _Workspace(fp, z.shape[-1])
    r, t = _sample_fast(fp, ws, sigma_rad, sigma_m, z, z[3:].astype(np.float32))
    return np.ascontiguousarray(_soa_view(r)), np.ascontiguousarray(t.transpose(2, 1, 0))


def _plan_nominal(plan: _Plan, poses: Array) -> Array:
    """(6, n_slots) nominal ``{x, y, z, φ, θ, ψ}`` of every slot."""
    return np.array([_nominal(poses, i, j) for i, j in plan.slot_key]).T.copy()


def _sample(
    plan: _Plan, nominal: Array, sigma_rad: float, sigma_m: float, z: Array
) -> tuple[Array, Array]:
    """:func:`sample_paths` on a prepared plan; ``z``: (6, n_slots, C) standard noise."""
    scale = np.array([sigma_m] * 3 + [sigma_rad] * 3)[:, None, None]
    params = nominal[:, :, None] + z * scale  # eq. 21, (6, n_slots, C)
    slot_r = rpy_matrix(params[3], params[4], params[5])  # (n_slots, C, 3, 3)
    slot_t = np.moveaxis(params[:3], 0, -1)  # (n_slots, C, 3)
    edge_rt: list[tuple[Array, Array]] = []
    for slot_a, slot_b in plan.edges:
        rb, tb = slot_r[slot_b], slot_t[slot_b]
        if slot_a < 0:
            edge_rt.append((rb, tb))
        else:
            ra_inv, ta_inv = _inverse(slot_r[slot_a], slot_t[slot_a])
            edge_rt.append(_compose(ra_inv, ta_inv, rb, tb))
    n_chunk = z.shape[2]
    n_paths = len(plan.path_edges)
    out_r = np.empty((n_chunk, n_paths, 3, 3))
    out_t = np.empty((n_chunk, n_paths, 3))
    for k, seq in enumerate(plan.path_edges):
        r: Array | None = None
        t: Array | None = None
        for edge, inverted in seq:
            re, te = edge_rt[edge]
            if inverted:
                re, te = _inverse(re, te)
            if r is None or t is None:
                r, t = re, te
            else:
                r, t = _compose(r, t, re, te)
        if r is None or t is None:
            raise CalibrationError(f"MCS path {k}: expected at least one transform")
        out_r[:, k] = r
        out_t[:, k] = t
    return out_r, out_t


# --------------------------------------------------------------------------- fast SoA kernels
#
# The fast path (issue #4) keeps rotations as a structure of arrays: a
# (3, 3, n, C) array whose [i, j] entry is a contiguous (n, C) block (n
# transforms, C samples), translations as (3, n, C). A whole batched 3×3
# product is then a few element-wise numpy calls on large contiguous blocks
# instead of a batched ``@`` over tiny matrices, and every intermediate lives
# in a preallocated :class:`_Workspace` (fresh multi-100 kB temporaries cost a
# page fault per 4 kB page and doubled the run time).


def rpy_matrix_soa(
    cos_sin_phi: tuple[Array, Array],
    cos_sin_theta: tuple[Array, Array],
    cos_sin_psi: tuple[Array, Array],
    out: Array | None = None,
    tmp: Array | None = None,
) -> Array:
    """Eq. 10 from precomputed cosines and sines, structure-of-arrays: (3, 3, *shape).

    Same element formulas as :func:`calibrate.transforms.rpy_matrix` (tested
    equal to it), but takes ``(cos, sin)`` of ``φ, θ, ψ`` (arrays of one common
    shape) so the caller chooses how the trigonometry is computed, and returns
    entry ``[i, j]`` as a contiguous block of that shape. ``out`` (3, 3, *shape)
    and ``tmp`` (3, *shape) are optional preallocated buffers.
    """
    cf, sf = cos_sin_phi
    ct, st = cos_sin_theta
    cp, sp = cos_sin_psi
    if out is None:
        out = np.empty((3, 3, *cf.shape))
    if tmp is None:
        tmp = np.empty((3, *cf.shape))
    cf_st, sf_st, prod = tmp[0], tmp[1], tmp[2]
    np.multiply(cf, st, out=cf_st)
    np.multiply(sf, st, out=sf_st)
    np.multiply(cf, ct, out=out[0, 0])
    np.multiply(cf_st, sp, out=out[0, 1])
    out[0, 1] -= np.multiply(cp, sf, out=prod)
    np.multiply(sf, sp, out=out[0, 2])
    out[0, 2] += np.multiply(cf_st, cp, out=prod)
    np.multiply(ct, sf, out=out[1, 0])
    np.multiply(cf, cp, out=out[1, 1])
    out[1, 1] += np.multiply(sf_st, sp, out=prod)
    np.multiply(cp, sf_st, out=out[1, 2])
    out[1, 2] -= np.multiply(cf, sp, out=prod)
    np.negative(st, out=out[2, 0])
    np.multiply(ct, sp, out=out[2, 1])
    np.multiply(cp, ct, out=out[2, 2])
    return out


def _soa_compose(
    r1: Array, t1: Array, r2: Array, t2: Array, out_r: Array, out_t: Array, tmp_r: Array
) -> None:
    """SoA (R1, t1)·(R2, t2) = (R1 R2, R1 t2 + t1) into ``out_r`` (3, 3, n, C), ``out_t``
    (3, n, C); ``tmp_r`` is scratch of ``out_r``'s shape. Outputs must not alias inputs.

    Explicit sums of products per entry, each on a contiguous (n, C) block
    (faster than broadcasting whole (3, 3, n, C) operands)."""
    prod = tmp_r[0, 0]
    for i in range(3):
        for j in range(3):
            o = out_r[i, j]
            np.multiply(r1[i, 0], r2[0, j], out=o)
            o += np.multiply(r1[i, 1], r2[1, j], out=prod)
            o += np.multiply(r1[i, 2], r2[2, j], out=prod)
        o = out_t[i]
        np.multiply(r1[i, 0], t2[0], out=o)
        o += np.multiply(r1[i, 1], t2[1], out=prod)
        o += np.multiply(r1[i, 2], t2[2], out=prod)
        o += t1[i]


def _soa_inverse_compose(
    ra: Array, ta: Array, rb: Array, tb: Array, out_r: Array, out_t: Array, tmp_r: Array
) -> None:
    """SoA (Ra, ta)⁻¹·(Rb, tb) = (Raᵀ Rb, Raᵀ (tb − ta)); arguments as :func:`_soa_compose`."""
    prod, dt = tmp_r[0, 0], tmp_r[1]
    np.subtract(tb, ta, out=dt)
    for i in range(3):
        for j in range(3):
            o = out_r[i, j]
            np.multiply(ra[0, i], rb[0, j], out=o)
            o += np.multiply(ra[1, i], rb[1, j], out=prod)
            o += np.multiply(ra[2, i], rb[2, j], out=prod)
        o = out_t[i]
        np.multiply(ra[0, i], dt[0], out=o)
        o += np.multiply(ra[1, i], dt[1], out=prod)
        o += np.multiply(ra[2, i], dt[2], out=prod)


def _soa_inverse(r: Array, t: Array, out_r: Array, out_t: Array, tmp_t: Array) -> None:
    """SoA (R, t)⁻¹ = (Rᵀ, −Rᵀ t) into ``out_r``, ``out_t``; ``tmp_t`` scratch like ``t``."""
    out_r[...] = r.transpose(1, 0, 2, 3)
    np.multiply(r[0], t[0], out=out_t)
    out_t += np.multiply(r[1], t[1], out=tmp_t)
    out_t += np.multiply(r[2], t[2], out=tmp_t)
    np.negative(out_t, out=out_t)


Index = slice | npt.NDArray[np.intp]
"""Indices into a pool/path axis: a slice (gathers are views) or an index array (copies)."""


def _index(values: Sequence[int]) -> Index:
    """A slice where ``values`` are consecutive (a view, no copy), else an index array."""
    if values and list(values) == list(range(values[0], values[0] + len(values))):
        return slice(values[0], values[0] + len(values))
    return np.asarray(values, dtype=np.intp)


def _count(index: Index, n: int) -> int:
    return len(range(n)[index]) if isinstance(index, slice) else len(index)


@dataclass(frozen=True)
class _FastPlan:
    """:class:`_Plan` compiled for the SoA kernels.

    A "pool" of transforms per chunk holds, in order, the ``n_slots`` noisy
    slots, the derived pairwise edges ``inv(slot_a)·slot_b`` (``derived_a``,
    ``derived_b``: slot indices) and the inverses of the pool entries
    ``inverted`` that some path runs backwards. ``first``: pool index of every
    path's first transform; ``slot_order``: plan slot of every slot (see
    :func:`_compile_plan`); ``steps[s] = (paths, pool)``: the paths that have
    an (s+2)-th transform and its pool indices. ``nominal_*``: (3, n_slots, 1)
    nominal translations (m) and cos/sin of the nominal ``φ, θ, ψ``;
    ``angle_offset[a]``: whether any slot has a non-zero nominal angle ``a``.
    """

    n_slots: int
    n_derived: int
    n_inverted: int
    n_paths: int
    slot_order: npt.NDArray[np.intp]
    nominal_t: Array
    nominal_cos: Array
    nominal_sin: Array
    angle_offset: tuple[bool, ...]
    derived_a: Index
    derived_b: Index
    inverted: Index
    first: Index
    steps: tuple[tuple[Index, Index], ...]

    @property
    def n_pool(self) -> int:
        return self.n_slots + self.n_derived + self.n_inverted


def _compile_plan(plan: _Plan, nominal: Array) -> _FastPlan:
    """``nominal``: (6, n_slots) from :func:`_plan_nominal`.

    Slots, derived edges and inverses are renumbered in the order the path
    products use them (step by step, path by path), so that for the
    independent draws every gather of the kernels is a contiguous slice (a
    view) rather than a copy; ``slot_order`` maps the new slot numbers to the
    plan's (the noise is permuted to match, so the draws are the reference's).
    """
    n_slots = len(plan.slot_key)
    longest = max(len(seq) for seq in plan.path_edges)
    if any(not seq for seq in plan.path_edges):
        raise CalibrationError("MCS: expected at least one transform per path")
    uses = [
        (edge, inv)
        for s in range(longest)
        for seq in plan.path_edges
        if len(seq) > s
        for edge, inv in [seq[s]]
    ]
    derived: list[int] = []  # plan edge ids inv(slot_a)·slot_b, by first use
    inverted: list[int] = []  # plan edge ids some path runs backwards, by first use
    for edge, inv in uses:
        if plan.edges[edge][0] >= 0 and edge not in derived:
            derived.append(edge)
        if inv and edge not in inverted:
            inverted.append(edge)
    order: list[int] = []
    for slot in itertools.chain(
        (plan.edges[e][1] for e, _ in uses if plan.edges[e][0] < 0),
        (plan.edges[e][0] for e in derived),
        (plan.edges[e][1] for e in derived),
        range(n_slots),
    ):
        if slot not in order:
            order.append(slot)
    new_slot = {slot: p for p, slot in enumerate(order)}

    def pool_of(edge: int, inv: bool) -> int:
        if inv:
            return n_slots + len(derived) + inverted.index(edge)
        slot_a, slot_b = plan.edges[edge]
        return new_slot[slot_b] if slot_a < 0 else n_slots + derived.index(edge)

    seqs = [[pool_of(e, inv) for e, inv in seq] for seq in plan.path_edges]
    steps = []
    for s in range(1, longest):
        active = [k for k, q in enumerate(seqs) if len(q) > s]
        steps.append((_index(active), _index([seqs[k][s] for k in active])))
    nominal = nominal[:, order]
    angles = nominal[3:, :, None]
    return _FastPlan(
        n_slots=n_slots,
        n_derived=len(derived),
        n_inverted=len(inverted),
        n_paths=len(seqs),
        slot_order=np.asarray(order, dtype=np.intp),
        nominal_t=np.ascontiguousarray(nominal[:3, :, None]),
        nominal_cos=np.cos(angles),
        nominal_sin=np.sin(angles),
        angle_offset=tuple(bool(np.any(a != 0.0)) for a in nominal[3:]),
        derived_a=_index([new_slot[plan.edges[e][0]] for e in derived]),
        derived_b=_index([new_slot[plan.edges[e][1]] for e in derived]),
        inverted=_index([pool_of(e, False) for e in inverted]),
        first=_index([q[0] for q in seqs]),
        steps=tuple(steps),
    )


class _Workspace:
    """Preallocated buffers of :func:`_sample_fast` for chunks of ``c`` samples."""

    def __init__(self, fp: _FastPlan, c: int) -> None:
        s, d, k, n_inv = fp.n_slots, fp.n_derived, fp.n_paths, fp.n_inverted
        self.c = c
        self.d32 = np.empty((3, s, c), dtype=np.float32)
        self.trig32 = np.empty((3, s, c), dtype=np.float32)
        # nominal cos/sin expanded to full blocks: same-shape products are ~2× faster
        # than broadcasting an (n_slots, 1) column
        self.nominal_cos = np.ascontiguousarray(np.broadcast_to(fp.nominal_cos, (3, s, c)))
        self.nominal_sin = np.ascontiguousarray(np.broadcast_to(fp.nominal_sin, (3, s, c)))
        self.half_s = np.empty((3, s, c))
        self.half_c = np.empty((3, s, c))
        self.cos = np.empty((3, s, c))
        self.sin = np.empty((3, s, c))
        self.tmp = np.empty((3, s, c))
        self.pool_r = np.empty((3, 3, fp.n_pool, c))
        self.pool_t = np.empty((3, fp.n_pool, c))
        self.gather_r = np.empty((2, 3, 3, d, c))
        self.gather_t = np.empty((2, 3, d, c))
        self.der_tmp = np.empty((3, 3, d, c))
        self.inv_r = np.empty((3, 3, n_inv, c))
        self.inv_t = np.empty((2, 3, n_inv, c))
        self.path_r = np.empty((3, 3, k, c))
        self.path_t = np.empty((3, k, c))
        self.d_angles = np.empty((c, k, 3))
        self.d_t = np.empty((3, k, c))
        self.step = [
            (np.empty((4, 3, 3, _count(p, k), c)), np.empty((3, 3, _count(p, k), c)))
            for p, _ in fp.steps
        ]


def _gather(src: Array, index: Index, axis: int, out: Array) -> Array:
    """``src`` indexed along ``axis``: a view for a slice, else ``np.take`` into ``out``."""
    if isinstance(index, slice):
        return src[(slice(None),) * axis + (index,)]
    return np.take(src, index, axis=axis, out=out)


def _slot_rotations(
    fp: _FastPlan, ws: _Workspace, sigma_rad: float, z_angles32: npt.NDArray[np.float32]
) -> Array:
    """Eq. 21 rotations of the noisy slots into ``ws.pool_r[:, :, :n_slots]`` (returned).

    ``z_angles32``: (3, n_slots, C) standard noise of ``(Δφ, Δθ, Δψ)``, float32.
    Only the trigonometry of the *half noise angles* Δ/2 is float32 (≈9×
    faster than float64 here); the angle addition with the float64 nominal
    ``cos a₀, sin a₀`` (formulas in the body) and everything after it is
    float64. So zero noise gives the float64 nominal exactly, and a noisy
    cos/sin is off by ~10⁻⁷·|Δ| (float32's relative error on sin(Δ/2)), not
    by float32's resolution of numbers near 1 (which would be ~3·10⁻⁸ at any σ).
    """
    # s = sin(Δ/2), c = cos(Δ/2) in float32, then exactly (float64):
    # cos(a₀+Δ) = cos a₀ − 2s·sin(a₀+Δ/2),  sin(a₀+Δ) = sin a₀ + 2s·cos(a₀+Δ/2),
    # sin(a₀+Δ/2) = cos a₀·s + sin a₀·c,    cos(a₀+Δ/2) = cos a₀·c − sin a₀·s.
    np.multiply(z_angles32, np.float32(0.5 * sigma_rad), out=ws.d32)
    half_s, half_c, tmp = ws.half_s, ws.half_c, ws.tmp
    np.sin(ws.d32, out=ws.trig32)
    half_s[...] = ws.trig32
    np.cos(ws.d32, out=ws.trig32)
    half_c[...] = ws.trig32
    cos_a, sin_a = ws.cos, ws.sin
    for a in range(N_ANGLES):
        s, c, u, v = half_s[a], half_c[a], tmp[0], tmp[1]
        if fp.angle_offset[a]:
            c0, s0 = ws.nominal_cos[a], ws.nominal_sin[a]
            np.multiply(c0, s, out=u)
            u += np.multiply(s0, c, out=tmp[2])
            np.multiply(c0, c, out=v)
            v -= np.multiply(s0, s, out=tmp[2])
            np.multiply(s, u, out=cos_a[a])
            cos_a[a] *= -2.0
            cos_a[a] += c0
            np.multiply(s, v, out=sin_a[a])
            sin_a[a] *= 2.0
            sin_a[a] += s0
        else:
            np.multiply(s, s, out=cos_a[a])
            cos_a[a] *= -2.0
            cos_a[a] += 1.0
            np.multiply(s, c, out=sin_a[a])
            sin_a[a] *= 2.0
    return rpy_matrix_soa(
        (cos_a[0], sin_a[0]),
        (cos_a[1], sin_a[1]),
        (cos_a[2], sin_a[2]),
        ws.pool_r[:, :, : fp.n_slots],
        tmp,
    )


def _sample_fast(
    fp: _FastPlan,
    ws: _Workspace,
    sigma_rad: float,
    sigma_m: float,
    z: Array,
    z_angles32: npt.NDArray[np.float32],
) -> tuple[Array, Array]:
    """Fast :func:`_sample`: SoA rotations (3, 3, K, C) and translations (3, K, C) in ``ws``.

    ``z``: (6, n_slots, C) float64 standard noise in ``fp.slot_order``;
    ``z_angles32``: its angle rows ``z[3:]`` as float32 (see
    :func:`_slot_rotations`). The returned arrays are overwritten by the next
    call with the same ``ws``.
    """
    ns = fp.n_slots
    _slot_rotations(fp, ws, sigma_rad, z_angles32)
    pool_r, pool_t = ws.pool_r, ws.pool_t
    np.multiply(z[:3], sigma_m, out=pool_t[:, :ns])
    pool_t[:, :ns] += fp.nominal_t
    end = ns + fp.n_derived
    if fp.n_derived:
        _soa_inverse_compose(
            _gather(pool_r, fp.derived_a, 2, ws.gather_r[0]),
            _gather(pool_t, fp.derived_a, 1, ws.gather_t[0]),
            _gather(pool_r, fp.derived_b, 2, ws.gather_r[1]),
            _gather(pool_t, fp.derived_b, 1, ws.gather_t[1]),
            pool_r[:, :, ns:end],
            pool_t[:, ns:end],
            ws.der_tmp,
        )
    if fp.n_inverted:
        _soa_inverse(
            _gather(pool_r, fp.inverted, 2, ws.inv_r),
            _gather(pool_t, fp.inverted, 1, ws.inv_t[0]),
            pool_r[:, :, end:],
            pool_t[:, end:],
            ws.inv_t[1],
        )
    out_r, out_t = ws.path_r, ws.path_t
    if isinstance(fp.first, slice):
        out_r[...] = pool_r[:, :, fp.first]
        out_t[...] = pool_t[:, fp.first]
    else:
        np.take(pool_r, fp.first, axis=2, out=out_r)
        np.take(pool_t, fp.first, axis=1, out=out_t)
    for (paths, pool), (buf_r, buf_t) in zip(fp.steps, ws.step, strict=True):
        # buf_r: [R1 when gathered, R2 when gathered, product, scratch]; buf_t likewise
        r1 = _gather(out_r, paths, 2, buf_r[0])
        t1 = _gather(out_t, paths, 1, buf_t[0])
        r2 = _gather(pool_r, pool, 2, buf_r[1])
        t2 = _gather(pool_t, pool, 1, buf_t[1])
        _soa_compose(r1, t1, r2, t2, buf_r[2], buf_t[2], buf_r[3])
        out_r[:, :, paths] = buf_r[2]
        out_t[:, paths] = buf_t[2]
    return out_r, out_t


def n_noise_slots(paths: Sequence[PathT], sharing: Sharing = Sharing.INDEPENDENT) -> int:
    """Number of noisy base-transform draws per sample (6 noise terms each)."""
    return len(_make_plan(paths, sharing).slot_key)


def path_variables(rotations: Array, t_m: Array) -> Array:
    """(..., 6) ``(φ, θ, ψ, t_x, t_y, t_z)`` (eq. 11 angles in rad; m) of (R, t) pairs."""
    return np.concatenate([rpy_angles(rotations), t_m], axis=-1)


def eq22_sigma(std: npt.ArrayLike) -> Array:
    """Eq. 22: ``σ_M = √(Σ_k σ_k²) / K`` over axis −2 of (..., K, V) per-path deviations."""
    s = np.asarray(std, dtype=np.float64)
    return np.asarray(np.sqrt(np.sum(s * s, axis=-2)) / s.shape[-2], dtype=np.float64)


def gain_pct(sigma_combined: npt.ArrayLike, sigma_input: npt.ArrayLike) -> Array:
    """Eq. 23 in percent: ``100 · (1 − σ_M / σ_I)``."""
    return np.asarray(
        100.0 * (1.0 - np.asarray(sigma_combined, dtype=np.float64) / np.asarray(sigma_input)),
        dtype=np.float64,
    )


# --------------------------------------------------------------------------- simulation


def _wrap_angle_columns(d: Array) -> Array:
    """``d`` with its first three columns (angle differences, rad) wrapped into [−π, π), in
    place: a sensor facing backwards (ψ near ±π) scatters across the ±π cut, and its
    deviations from the truth are the short way round the circle."""
    a = d[..., :N_ANGLES]
    np.add(a, math.pi, out=a)
    np.remainder(a, 2.0 * math.pi, out=a)
    np.subtract(a, math.pi, out=a)
    return d


def _wrap_to_pi(x: Array) -> Array:
    """(..., 6) posture variables with the angles wrapped into [−π, π) (a copy)."""
    return _wrap_angle_columns(np.array(x, dtype=np.float64))


class _Moments:
    """Running float64 sums of d and d² (d = value − truth, angles the short way round)
    for a stable mean and std."""

    def __init__(self, shape: tuple[int, ...]) -> None:
        self.n = 0
        self.s1 = np.zeros(shape)
        self.s2 = np.zeros(shape)

    def add(self, d: Array) -> None:
        """Accumulate the samples of ``d`` (along axis 0)."""
        self.n += d.shape[0]
        self.s1 += d.sum(axis=0)
        self.s2 += (d * d).sum(axis=0)

    def mean(self) -> Array:
        return self.s1 / self.n

    def std(self) -> Array:
        var = (self.s2 - self.s1 * self.s1 / self.n) / (self.n - 1)
        return np.asarray(np.sqrt(np.maximum(var, 0.0)), dtype=np.float64)


class _RowMoments:
    """Per-path (K, 6) and combined (6,) moments of one input uncertainty."""

    def __init__(self, k: int) -> None:
        self.per_path = _Moments((k, 6))
        self.svd = _Moments((6,))
        self.euler = _Moments((6,))


def _soa_view(r: Array) -> Array:
    """(3, 3, K, C) SoA rotations as the (C, K, 3, 3) view (no copy) the AoS functions take."""
    return r.transpose(3, 2, 0, 1)


def _accumulate_fast(
    acc: _RowMoments, ws: _Workspace, r: Array, t: Array, truth: Array, measured: bool
) -> None:
    """Add one chunk of SoA path products, r (3, 3, K, C), t (3, K, C), to ``acc``."""
    c = t.shape[2]
    rotations = _soa_view(r)
    angles = rpy_angles(rotations)  # (C, K, 3): eq. 11 on zero-copy views
    d_ang, d_t = ws.d_angles, ws.d_t
    np.subtract(angles, truth[:3], out=d_ang)
    _wrap_angle_columns(d_ang)  # (C, K, 3): every column an angle, the short way round
    np.subtract(t, truth[3:, None, None], out=d_t)
    m = acc.per_path
    m.n += c
    m.s1[:, :3] += d_ang.sum(axis=0)
    m.s2[:, :3] += np.einsum("cka,cka->ka", d_ang, d_ang)
    m.s1[:, 3:] += d_t.sum(axis=-1).T
    m.s2[:, 3:] += np.einsum("akc,akc->ka", d_t, d_t)
    if measured:
        combined = np.empty((c, 6))
        combined[:, 3:] = t.mean(axis=1).T  # combine_translations (equal weights)
        combined[:, :3] = rpy_angles(combine_svd_polar(rotations))
        acc.svd.add(_wrap_angle_columns(combined - truth))
        # combine_euler = RPY(mean angles); eq. 11 of it is the mean with φ, ψ wrapped
        mean = euler_mean_angles(angles)
        mean[:, ::2] = np.remainder(mean[:, ::2] + math.pi, 2.0 * math.pi) - math.pi
        combined[:, :3] = mean
        acc.euler.add(_wrap_angle_columns(combined - truth))


def _simulate(
    poses: Array,
    paths: Sequence[PathT],
    sigmas_rad: Sequence[float],
    sigmas_m: Sequence[float],
    pdf: Pdf,
    n_samples: int,
    rng: np.random.Generator,
    sharing: Sharing,
    measured: bool,
    reference: bool = False,
) -> tuple[McsRow, ...]:
    """All rows at once. The standardised noise of a chunk is drawn once and scaled
    for every input uncertainty (common random numbers: each row is an unbiased
    estimate; rows are positively correlated, so the gain curve is smooth).

    ``reference=True`` runs the original all-float64 implementation
    (:func:`calibrate.transforms.rpy_matrix`, batched ``@``,
    :func:`calibrate.combine.combine_svd` / :func:`calibrate.combine.combine_euler`)
    on the same draws; the default is the SoA fast path (see :func:`_sample_fast`).
    """
    if n_samples < 2:
        raise CalibrationError(f"MCS: expected at least 2 samples, got {n_samples}")
    target = paths[0][-1]
    truth = np.concatenate([poses[target - 1, 3:], poses[target - 1, :3]])
    plan = _make_plan(paths, sharing)
    nominal = _plan_nominal(plan, poses)
    fast_plan = _compile_plan(plan, nominal)
    workspaces: dict[int, _Workspace] = {}
    n_slots = len(plan.slot_key)
    k = len(paths)
    acc = [_RowMoments(k) for _ in sigmas_rad]
    done = 0
    while done < n_samples:
        c = min(CHUNK_SAMPLES, n_samples - done)
        z = _standard_noise(rng, pdf, (6, n_slots, c))
        z_fast = z[:, fast_plan.slot_order] if not reference else z
        z_angles32 = z_fast[3:].astype(np.float32)
        for i, (sr, sm) in enumerate(zip(sigmas_rad, sigmas_m, strict=True)):
            if not reference:
                if c not in workspaces:
                    workspaces[c] = _Workspace(fast_plan, c)
                ws = workspaces[c]
                r_soa, t_soa = _sample_fast(fast_plan, ws, sr, sm, z_fast, z_angles32)
                _accumulate_fast(acc[i], ws, r_soa, t_soa, truth, measured)
                continue
            r, t = _sample(plan, nominal, sr, sm, z)
            acc[i].per_path.add(_wrap_angle_columns(path_variables(r, t) - truth))
            if measured:
                t_mean = combine_translations(t)
                acc[i].svd.add(_wrap_angle_columns(path_variables(combine_svd(r), t_mean) - truth))
                acc[i].euler.add(
                    _wrap_angle_columns(path_variables(combine_euler(r), t_mean) - truth)
                )
        done += c
    nan = np.full(6, np.nan)
    rows: list[McsRow] = []
    for a, sr, sm in zip(acc, sigmas_rad, sigmas_m, strict=True):
        std = a.per_path.std()
        sigma_eq22 = eq22_sigma(std)
        sigma_in = np.array([sr] * N_ANGLES + [sm] * N_ANGLES)
        std_svd = a.svd.std() if measured else nan
        std_euler = a.euler.std() if measured else nan
        mean = _wrap_to_pi(a.per_path.mean() + truth)
        rows.append(
            McsRow(
                pdf=pdf,
                sigma_rad=float(sr),
                sigma_m=float(sm),
                n_samples=int(n_samples),
                mean=mean,
                std=std,
                overall_mean=_overall_mean(a.per_path.mean(), truth),
                sigma_eq22=sigma_eq22,
                gain_pct=gain_pct(sigma_eq22, sigma_in),
                mean_svd=_wrap_to_pi(a.svd.mean() + truth) if measured else nan,
                std_svd=std_svd,
                std_euler=std_euler,
                gain_svd_pct=gain_pct(std_svd, sigma_in),
                gain_euler_pct=gain_pct(std_euler, sigma_in),
            )
        )
    return tuple(rows)


def run_mcs(
    poses_xyz_rpy: npt.ArrayLike | None = None,
    *,
    target: int = 1,
    sigmas_rad: Sequence[float] = PAPER_SIGMAS,
    sigmas_m: Sequence[float] | None = None,
    pdf: Pdf | str = Pdf.GAUSSIAN,
    n_samples: int = DEFAULT_SAMPLES,
    seed: int = 0,
    max_length: int | None = None,
    paths: Sequence[PathT] | None = None,
    sharing: Sharing | str = Sharing.INDEPENDENT,
    measured: bool = True,
    reference: bool = False,
) -> McsResult:
    """Section 4's simulation; with no arguments, Table 4's set-up (Gaussian, all paths, 0→1).

    ``poses_xyz_rpy``: (N−1, 6) nominal poses of sensors 1..N−1 w.r.t. the
    reference (x_m, y_m, z_m, φ, θ, ψ in rad; φ about z, eq. 10); default
    :func:`atlascar2_poses`. ``sigmas_m`` defaults to ``sigmas_rad`` (the
    paper uses the same numbers). ``paths`` overrides the enumeration
    (:func:`calibrate.paths.enumerate_paths` up to ``max_length``). One seeded
    generator draws the standard noise of each chunk once and it is scaled for
    every row (common random numbers), so a run is reproducible from ``seed``.
    ``measured=False`` skips the per-sample combinations (their fields are NaN).
    ``reference=True`` uses the original all-float64 implementation on the same
    draws (slower; kept to test and benchmark the fast path against).
    Raises :class:`CalibrationError` naming any bad argument.
    """
    poses = check_poses(atlascar2_poses() if poses_xyz_rpy is None else poses_xyz_rpy)
    n_sensors = poses.shape[0] + 1
    if not 0 < target < n_sensors:
        what = "the reference (0)" if target == 0 else f"{target}"
        raise CalibrationError(
            f"MCS: target sensor {what} is not a non-reference sensor: "
            f"expected an index in 1..{n_sensors - 1}"
        )
    rad, met = check_sigmas(sigmas_rad, sigmas_rad if sigmas_m is None else sigmas_m)
    try:
        pdf_e = Pdf(pdf)
        sharing_e = Sharing(sharing)
    except ValueError as exc:
        raise CalibrationError(
            f"MCS: {exc}; expected pdf in {', '.join(p.value for p in Pdf)} and sharing in "
            f"{', '.join(s.value for s in Sharing)}"
        ) from None
    if max_length is not None and max_length < 1:
        raise CalibrationError(f"MCS: expected max_length >= 1, got {max_length}")
    chosen = (
        [tuple(p) for p in paths]
        if paths is not None
        else enumerate_paths(n_sensors, 0, target, max_length=max_length)
    )
    for p in chosen:
        if len(p) < 2 or p[0] != 0 or p[-1] != target:
            raise CalibrationError(f"MCS path {p}: expected a path from 0 to {target}")
    rng = np.random.default_rng(seed)
    rows = _simulate(poses, chosen, rad, met, pdf_e, n_samples, rng, sharing_e, measured, reference)
    truth = np.concatenate([poses[target - 1, 3:], poses[target - 1, :3]])
    return McsResult(
        target=target,
        n_sensors=n_sensors,
        paths=tuple(chosen),
        truth=truth,
        pdf=pdf_e,
        sharing=sharing_e,
        seed=seed,
        rows=rows,
    )


# --------------------------------------------------------------------------- serialisation

UNITS: dict[str, str] = {
    "phi": "rad",
    "theta": "rad",
    "psi": "rad",
    "tx": "m",
    "ty": "m",
    "tz": "m",
}


def _overall_mean(d_mean: Array, truth: Array) -> Array:
    """(6,) mean over paths of the (K, 6) per-path mean deviations, added to the truth and
    wrapped (averaging deviations, not angles, keeps ±π from averaging to 0)."""
    return _wrap_to_pi(d_mean.mean(axis=0) + truth)


def _num(x: float) -> float | None:
    return None if not math.isfinite(x) else float(x)


def relative_deviation_pct(mean: float, truth: float, *, angle: bool = False) -> float:
    """Tables 4–6's Δ_r in percent: ``100 · |x̄ − x| / |x̄|``; NaN when the truth is 0.

    The paper divides by the simulated mean x̄, not by the true value x: its
    Table 4 row σ = 0.3 (t̄_y = −0.72 m, truth −1 m) prints 39 % = 0.28 / 0.72,
    not 28 %; every row of Tables 4–6 fits this definition. A variable whose truth
    is 0 has no meaningful relative deviation (it would read 100 % for any x̄ ≠ 0):
    NaN, and :func:`row_to_dict` reports the absolute deviation beside it. ``angle``:
    the difference is taken the short way round the circle (rad).
    """
    if truth == 0.0 or mean == 0.0:
        return math.nan
    return 100.0 * absolute_deviation(mean, truth, angle=angle) / abs(mean)


def absolute_deviation(mean: float, truth: float, *, angle: bool = False) -> float:
    """``|x̄ − x|`` in the variable's unit; ``angle``: the short way round the circle (rad)."""
    d = mean - truth
    if angle:
        d = (d + math.pi) % (2.0 * math.pi) - math.pi
    return abs(d)


def row_to_dict(row: McsRow, result: McsResult) -> dict[str, object]:
    """One JSON row: ``pdf``, ``sigma_rad``, ``sigma_m`` (inputs) and per variable
    ``mean``/``std`` per path, ``sigma_m`` (σ_M of eq. 22, in the variable's unit),
    ``gain_pct`` (eq. 23) and ``gain_measured_pct`` (``svd`` and ``euler``).

    Angles in radians, translations in metres (``unit``); NaN becomes ``None``.
    """
    out: dict[str, object] = {
        "pdf": row.pdf.value,
        "sigma_rad": row.sigma_rad,
        "sigma_m": row.sigma_m,
        "n_samples": row.n_samples,
        "sharing": result.sharing.value,
        "target": result.target,
        "paths": [list(p) for p in result.paths],
    }
    for v, name in enumerate(VARIABLES):
        truth = float(result.truth[v])
        overall = float(row.overall_mean[v])
        out[name] = {
            "unit": UNITS[name],
            "truth": truth,
            "mean": [float(x) for x in row.mean[:, v]],
            "std": [float(x) for x in row.std[:, v]],
            "overall_mean": overall,
            "relative_deviation_pct": _num(
                relative_deviation_pct(overall, truth, angle=v < N_ANGLES)
            ),
            "absolute_deviation": absolute_deviation(overall, truth, angle=v < N_ANGLES),
            "sigma_m": float(row.sigma_eq22[v]),
            "gain_pct": float(row.gain_pct[v]),
            "std_measured": {
                "svd": _num(float(row.std_svd[v])),
                "euler": _num(float(row.std_euler[v])),
            },
            "gain_measured_pct": {
                "svd": _num(float(row.gain_svd_pct[v])),
                "euler": _num(float(row.gain_euler_pct[v])),
            },
        }
    return out
