"""Monte Carlo uncertainty propagation (calibrate.mcs) against independent truth.

Tolerances come from the Monte Carlo standard error (SE). For a sample standard
deviation s of n draws of an (approximately) Gaussian variable, SE(s) ≈ s/√(2n)
(for a uniform variable, kurtosis 9/5: s·√(0.8/(4n))). The paper's numbers carry
their own SE (10⁵ samples) and their rounding (half the last printed digit).
Every check allows Z = 4 standard errors, so a correct implementation fails one
check with probability ~6e-5 while an error of a few SE is caught.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from ballcal.calibrate.errors import CalibrationError
from ballcal.calibrate.mcs import (
    PAPER_SIGMAS,
    Pdf,
    Sharing,
    atlascar2_poses,
    eq22_sigma,
    gain_pct,
    n_noise_slots,
    relative_deviation_pct,
    row_to_dict,
    run_mcs,
    sample_paths,
)
from ballcal.calibrate.paths import enumerate_paths

Z = 4.0
DEG = math.pi / 180.0
PAPER_N = 100_000
# Base draws per path 0->1 in the paper's model: 0T1 | 0T2·(0T2⁻¹0T1) | ... (eq. 19)
BASE_DRAWS = np.array([1, 3, 3, 5, 5])


def se_std(s: np.ndarray | float, n: int, kurtosis: float = 3.0) -> np.ndarray:
    """Standard error of a sample standard deviation s of n draws."""
    return np.asarray(s) * np.sqrt((kurtosis - 1.0) / (4.0 * n))


# --------------------------------------------------------------------------- the paper's tables

# Table 3 (σ = 0.1, Gaussian): per-path std of phi (deg) and t_y (m), then σ_M.
TABLE3_PHI_DEG = [5.723, 10.031, 9.985, 12.978, 12.952]
TABLE3_PHI_SM_DEG = 4.7718
TABLE3_TY_M = [0.100, 0.178, 0.177, 0.232, 0.236]
TABLE3_TY_SM_M = 0.0854
# Table 4 rows (Gaussian, 5 paths): sigma -> (σ_M phi deg, σ_M ty m, G phi %, G ty %).
TABLE4 = {
    0.01: (0.47, 0.01, 17.5, 16.9),
    0.2: (9.92, 0.18, 13.5, 9.5),
}


@pytest.fixture(scope="module")
def table4_run() -> object:
    return run_mcs(sigmas_rad=[0.01, 0.1, 0.2], n_samples=20_000, seed=11, measured=False)


def _allowed(ours_se: np.ndarray, paper_value: np.ndarray, digits: float) -> np.ndarray:
    """Z·(combined SE) + the paper's rounding half-unit."""
    paper_se = se_std(paper_value, PAPER_N)
    return Z * np.sqrt(ours_se**2 + paper_se**2) + 0.5 * digits


def test_table3_per_path_std_and_sigma_m(table4_run: object) -> None:
    row = table4_run.rows[1]  # type: ignore[attr-defined]
    n = row.n_samples
    phi = row.std[:, 0] / DEG
    ty = row.std[:, 4]
    paper_phi = np.array(TABLE3_PHI_DEG)
    paper_ty = np.array(TABLE3_TY_M)
    np.testing.assert_array_less(
        np.abs(phi - paper_phi), _allowed(se_std(phi, n), paper_phi, 0.001)
    )
    np.testing.assert_array_less(np.abs(ty - paper_ty), _allowed(se_std(ty, n), paper_ty, 0.001))
    # σ_M = √Σσ_k²/K: dσ_M = Σ σ_k dσ_k / (K² σ_M)
    k = len(phi)
    for std, sm, paper_sm, digits in (
        (phi, row.sigma_eq22[0] / DEG, TABLE3_PHI_SM_DEG, 1e-4),
        (ty, row.sigma_eq22[4], TABLE3_TY_SM_M, 1e-4),
    ):
        se_sm = np.sqrt(np.sum((std * se_std(std, n)) ** 2)) / (k * k * sm)
        se_paper = np.sqrt(np.sum((std * se_std(std, PAPER_N)) ** 2)) / (k * k * sm)
        assert abs(sm - paper_sm) < Z * math.hypot(se_sm, se_paper) + 0.5 * digits


@pytest.mark.parametrize("sigma", sorted(TABLE4))
def test_table4_rows(table4_run: object, sigma: float) -> None:
    row = next(r for r in table4_run.rows if r.sigma_rad == sigma)  # type: ignore[attr-defined]
    n, k = row.n_samples, row.std.shape[0]
    sm_phi_deg, sm_ty, g_phi, g_ty = TABLE4[sigma]
    for var, paper_sm, unit, paper_g in ((0, sm_phi_deg, DEG, g_phi), (4, sm_ty, 1.0, g_ty)):
        std = row.std[:, var]
        sm = row.sigma_eq22[var]
        se_sm = np.sqrt(np.sum((std * se_std(std, n)) ** 2)) / (k * k * sm)
        se_sm_paper = np.sqrt(np.sum((std * se_std(std, PAPER_N)) ** 2)) / (k * k * sm)
        se_comb = math.hypot(se_sm, se_sm_paper)
        # σ_M as printed (2 decimals in Table 4)
        assert abs(sm / unit - paper_sm) < Z * se_comb / unit + 0.005
        # G = 100(1 − σ_M/σ_I): SE_G = 100·SE(σ_M)/σ_I; printed to 0.1 %
        assert abs(row.gain_pct[var] - paper_g) < Z * 100.0 * se_comb / sigma + 0.05


# --------------------------------------------------------------------------- analytic truth


def test_small_sigma_matches_first_order_theory() -> None:
    """At σ → 0 with rotations about z only, the noise is isotropic, so every path's angle
    std is √m·σ (m = base draws in the path, eq. 19 with independent copies) and eq. 22
    gives G = 1 − √17/5 = 17.54 %; the direct path's translation std is exactly σ."""
    sigma, n = 1e-3, 20_000
    res = run_mcs(sigmas_rad=[sigma], n_samples=n, seed=3)
    row = res.rows[0]
    expected = np.sqrt(BASE_DRAWS)[:, None] * sigma
    for var in range(3):
        got = row.std[:, var]
        np.testing.assert_array_less(
            np.abs(got - expected[:, 0]), Z * se_std(expected[:, 0], n) + 1e-3 * expected[:, 0]
        )
    assert abs(row.std[0, 3] - sigma) < Z * se_std(sigma, n)
    np.testing.assert_allclose(row.mean[0], res.truth, atol=Z * sigma / math.sqrt(n))
    g_theory = 100.0 * (1.0 - math.sqrt(BASE_DRAWS.sum()) / len(BASE_DRAWS))
    se_g = 100.0 * se_std(sigma, n) / sigma  # SE of σ_M/σ_I is at most SE of one path's std
    assert abs(row.gain_pct[0] - g_theory) < Z * se_g
    # measured: independent paths, the Euler mean is the arithmetic mean of φ_k
    assert abs(row.gain_euler_pct[0] - g_theory) < Z * se_g
    assert abs(row.gain_svd_pct[0] - g_theory) < Z * se_g


def test_shared_noise_cancels_the_gain_for_angles() -> None:
    """With each pairwise transform drawn once and reused (``shared``), the first-order φ
    noise of the five paths sums to b1 + 2b2 + 2b3 + 2b1' − 2b2' + 2b1'' − 2b3''
    (variance 25σ²): the mean has std σ, gain 0 %, while eq. 22 still says 17.5 %."""
    sigma, n = 1e-3, 20_000
    row = run_mcs(sigmas_rad=[sigma], n_samples=n, seed=5, sharing="shared").rows[0]
    se_g = 100.0 * se_std(sigma, n) / sigma
    assert abs(row.gain_euler_pct[0]) < Z * se_g
    assert abs(row.gain_svd_pct[0]) < Z * se_g
    assert abs(row.gain_pct[0] - 17.54) < Z * se_g


def test_pairwise_noise_eq22_overstates_the_gain() -> None:
    """Each pair measured once (``pairwise``): paths carry 1, 2, 2, 3, 3 draws, so eq. 22
    gives 1 − √11/5 = 33.7 %, but the shared draws make the φ noise of the mean
    (a01 + 2a02 + 2a03 − 2a12 − 2a13)/5 (variance 17σ²/25): measured G = 1 − √17/5."""
    sigma, n = 1e-3, 20_000
    row = run_mcs(sigmas_rad=[sigma], n_samples=n, seed=6, sharing="pairwise").rows[0]
    se_g = 100.0 * se_std(sigma, n) / sigma
    assert abs(row.gain_pct[0] - 100.0 * (1.0 - math.sqrt(11.0) / 5.0)) < Z * se_g
    for measured in (row.gain_euler_pct[0], row.gain_svd_pct[0]):
        assert abs(measured - 100.0 * (1.0 - math.sqrt(17.0) / 5.0)) < Z * se_g


def test_translations_measured_equals_eq22_when_paths_independent() -> None:
    """The combined translation is the arithmetic mean, so with independent paths its
    variance is exactly Σσ_k²/K² (eq. 22): measured and eq. 22 agree within MC error."""
    n = 20_000
    row = run_mcs(sigmas_rad=[0.1], n_samples=n, seed=8).rows[0]
    for var in (3, 4, 5):
        sm = row.sigma_eq22[var]
        assert abs(row.std_euler[var] - sm) < Z * math.sqrt(2) * se_std(sm, n)
        assert row.std_euler[var] == row.std_svd[var]


def test_uniform_pdfs_have_the_stated_spread() -> None:
    """The direct path carries exactly one draw: its spread is the input PDF's."""
    sigma, n = 0.05, 20_000
    for pdf, std, kurt in (("uniform", sigma, 1.8), ("uniform-width", sigma / math.sqrt(12), 1.8)):
        row = run_mcs(sigmas_rad=[sigma], n_samples=n, seed=2, pdf=pdf, measured=False).rows[0]
        for var in range(6):
            assert abs(row.std[0, var] - std) < Z * se_std(std, n, kurt)


def test_sample_paths_without_noise_is_the_nominal_transform() -> None:
    poses = atlascar2_poses()
    paths = enumerate_paths(4, 0, 1)
    z = np.zeros((n_noise_slots(paths), 3, 6))
    r, t = sample_paths(poses, paths, 0.1, 0.1, z)
    from ballcal.calibrate.transforms import from_xyz_rpy

    truth = from_xyz_rpy(*poses[0])
    np.testing.assert_allclose(r, np.broadcast_to(truth[:3, :3], r.shape), atol=1e-12)
    np.testing.assert_allclose(t, np.broadcast_to(truth[:3, 3], t.shape), atol=1e-12)
    assert n_noise_slots(paths) == 17  # 1 + 3 + 3 + 5 + 5 (paper: 30 sources = 5·6 in path 4)
    assert n_noise_slots(paths, Sharing.SHARED) == 9  # 3 reference edges + 3 derived (2 each)
    assert n_noise_slots(paths, Sharing.PAIRWISE) == 6  # the 6 pairs, one draw each
    for sharing in Sharing:
        z = np.zeros((n_noise_slots(paths, sharing), 2, 6))
        r, t = sample_paths(poses, paths, 0.1, 0.1, z, sharing)
        np.testing.assert_allclose(r, np.broadcast_to(truth[:3, :3], r.shape), atol=1e-12)
        np.testing.assert_allclose(t, np.broadcast_to(truth[:3, 3], t.shape), atol=1e-12)


def test_eq22_and_gain_formulas() -> None:
    std = np.array([[1.0, 2.0], [1.0, 2.0], [1.0, 2.0], [1.0, 2.0]])
    np.testing.assert_allclose(eq22_sigma(std), [0.5, 1.0])  # √4·s/4
    np.testing.assert_allclose(gain_pct(0.5, 1.0), 50.0)
    # Table 4 row σ = 0.3: t̄_y = −0.72, truth −1 → 39 % as printed
    assert round(relative_deviation_pct(-0.72, -1.0)) == 39


def test_seed_reproducible_and_rows_ordered() -> None:
    a = run_mcs(sigmas_rad=[0.05, 0.1], n_samples=500, seed=4, measured=False)
    b = run_mcs(sigmas_rad=[0.05, 0.1], n_samples=500, seed=4, measured=False)
    c = run_mcs(sigmas_rad=[0.05, 0.1], n_samples=500, seed=5, measured=False)
    np.testing.assert_array_equal(a.rows[1].std, b.rows[1].std)
    assert not np.array_equal(a.rows[1].std, c.rows[1].std)
    assert [r.sigma_rad for r in a.rows] == [0.05, 0.1]
    assert len(PAPER_SIGMAS) == 12


def test_five_sensors_any_target_first_order() -> None:
    """N = 5, target 3, rotations about z only: 16 paths (Table 1: 1 + 3 + 6 + 6); a path of
    length L holds 1 + 2(L − 1) independent base draws, so its angle std is √(2L − 1)·σ."""
    deg = math.pi / 180.0
    poses = np.array(
        [
            [0.5, -1.0, 0.2, 30 * deg, 0.0, 0.0],
            [0.3, 1.0, 0.1, -40 * deg, 0.0, 0.0],
            [1.0, 0.2, 0.5, 10 * deg, 0.0, 0.0],
            [-0.4, 0.6, 0.0, 120 * deg, 0.0, 0.0],
        ]
    )
    sigma, n = 1e-3, 4_000
    res = run_mcs(poses, target=3, sigmas_rad=[sigma], n_samples=n, seed=9, measured=False)
    assert len(res.paths) == 16 and all(p[0] == 0 and p[-1] == 3 for p in res.paths)
    lengths = np.array([len(p) - 1 for p in res.paths])
    expected = np.sqrt(2 * lengths - 1) * sigma
    for var in range(3):
        np.testing.assert_array_less(
            np.abs(res.rows[0].std[:, var] - expected), Z * se_std(expected, n) + 1e-3 * expected
        )
    np.testing.assert_allclose(res.truth[[3, 4, 5, 0]], [1.0, 0.2, 0.5, 10 * deg])


def test_table5_uses_three_paths() -> None:
    res = run_mcs(sigmas_rad=[0.1], n_samples=200, max_length=2, measured=False)
    assert res.paths == ((0, 1), (0, 2, 1), (0, 3, 1))


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"sigmas_rad": [-0.1]}, "sigma_rad must be a positive"),
        ({"sigmas_rad": [0.1], "sigmas_m": [0.1, 0.2]}, "as many angle sigmas"),
        ({"target": 0}, "target sensor the reference"),
        ({"target": 4}, "expected an index in 1..3"),
        ({"poses_xyz_rpy": np.zeros((1, 6))}, "at least 3 sensors"),
        ({"poses_xyz_rpy": np.zeros((3, 5))}, "(N-1, 6)"),
        ({"pdf": "cauchy"}, "expected pdf in"),
        ({"max_length": 0}, "max_length >= 1"),
        ({"n_samples": 1}, "at least 2 samples"),
    ],
)
def test_bad_input_names_the_problem(kwargs: dict[str, object], message: str) -> None:
    with pytest.raises(CalibrationError, match=message.replace("(", r"\(").replace(")", r"\)")):
        run_mcs(**{"n_samples": 10, **kwargs})  # type: ignore[arg-type]


def test_pdf_enum_values() -> None:
    assert {p.value for p in Pdf} == {"gaussian", "uniform", "uniform-width"}


# --------------------------------------------------------------------------- fast path (issue #4)

# Five sensors with non-zero nominal θ and ψ (the angle-addition branch of every
# angle) and 16 paths (gathers that are index arrays, not slices).
POSES5 = np.array(
    [
        [0.5, -1.0, 0.2, 30 * DEG, 10 * DEG, -5 * DEG],
        [0.3, 1.0, 0.1, -40 * DEG, 0.0, 20 * DEG],
        [1.0, 0.2, 0.5, 10 * DEG, -15 * DEG, 0.0],
        [-0.4, 0.6, 0.0, 170 * DEG, 5 * DEG, 175 * DEG],
    ]
)


@pytest.mark.parametrize(
    "kwargs",
    [
        {},
        {"sharing": "shared"},
        {"sharing": "pairwise"},
        {"max_length": 2, "pdf": "uniform"},
        {"poses_xyz_rpy": POSES5, "target": 3},
        {"poses_xyz_rpy": POSES5, "target": 2, "sharing": "shared", "max_length": 3},
    ],
)
def test_fast_path_equals_float64_reference(kwargs: dict[str, object]) -> None:
    """The fast path (float32 trigonometry of the noise angles, SoA products, Newton
    polar combine) against the original all-float64 implementation on the same
    draws: every statistic agrees to far below its Monte Carlo standard error
    (< 1e-3 SE), i.e. float32 does not bias anything; the rows include σ = 0.5,
    where the angles wrap and the sums of rotations get near-singular."""
    n = 3_000
    common = {"sigmas_rad": [0.01, 0.1, 0.5], "n_samples": n, "seed": 21, **kwargs}
    fast = run_mcs(**common)  # type: ignore[arg-type]
    ref = run_mcs(**common, reference=True)  # type: ignore[arg-type]
    assert fast.paths == ref.paths
    for f, r in zip(fast.rows, ref.rows, strict=True):
        se_path = r.std / math.sqrt(n)  # SE of a mean; SE of a std is 1/√2 of it
        np.testing.assert_array_less(np.abs(f.mean - r.mean), 1e-3 * se_path)
        np.testing.assert_array_less(np.abs(f.std - r.std), 1e-3 * se_path)
        for name in ("mean_svd", "std_svd", "std_euler"):
            se = getattr(r, name.replace("mean", "std")) / math.sqrt(n)
            np.testing.assert_array_less(np.abs(getattr(f, name) - getattr(r, name)), 1e-3 * se)


def test_fast_sample_paths_close_to_reference_per_sample() -> None:
    """Per sample, float32 noise trigonometry moves entries by ~1e-7·|Δ| (m, for t) only."""
    paths = enumerate_paths(4, 0, 1)
    rng = np.random.default_rng(7)
    for sharing in Sharing:
        z = rng.standard_normal((n_noise_slots(paths, sharing), 500, 6))
        for sigma in (1e-3, 0.5):
            r, t = sample_paths(atlascar2_poses(), paths, sigma, sigma, z, sharing)
            r0, t0 = sample_paths(
                atlascar2_poses(), paths, sigma, sigma, z, sharing, reference=True
            )
            assert r.shape == r0.shape and t.shape == t0.shape
            np.testing.assert_allclose(r, r0, rtol=0, atol=1e-5 * sigma)
            np.testing.assert_allclose(t, t0, rtol=0, atol=1e-5 * sigma)


def test_rpy_matrix_soa_equals_rpy_matrix() -> None:
    """Eq. 10's element formulas (shared by rpy_matrix) against rotz(φ)·roty(θ)·rotx(ψ)."""
    from ballcal.calibrate.mcs import rpy_matrix_soa
    from ballcal.calibrate.transforms import rpy_matrix

    a = np.random.default_rng(3).uniform(-math.pi, math.pi, (3, 4, 5))
    cs = [(np.cos(x), np.sin(x)) for x in a]
    soa = rpy_matrix_soa(cs[0], cs[1], cs[2])
    (cf, sf), (ct, st), (cp, sp) = cs
    one, zero = np.ones_like(cf), np.zeros_like(cf)
    rotz = np.stack([cf, -sf, zero, sf, cf, zero, zero, zero, one], -1).reshape(4, 5, 3, 3)
    roty = np.stack([ct, zero, st, zero, one, zero, -st, zero, ct], -1).reshape(4, 5, 3, 3)
    rotx = np.stack([one, zero, zero, zero, cp, -sp, zero, sp, cp], -1).reshape(4, 5, 3, 3)
    product = rotz @ roty @ rotx
    np.testing.assert_allclose(np.moveaxis(soa, (0, 1), (-2, -1)), product, rtol=0, atol=1e-15)
    np.testing.assert_allclose(rpy_matrix(a[0], a[1], a[2]), product, rtol=0, atol=1e-15)


def _random_rotations(
    rng: np.random.Generator, shape: tuple[int, ...], spread: float
) -> np.ndarray:
    from ballcal.calibrate.transforms import rpy_matrix

    a = rng.normal(0.0, spread, (*shape, 3)) + np.array([0.6, -0.2, 0.3])
    return rpy_matrix(a[..., 0], a[..., 1], a[..., 2])


@pytest.mark.parametrize("spread", [0.0, 1e-6, 0.01, 0.3, 1.0, 3.0])
def test_combine_svd_polar_equals_combine_svd(spread: float) -> None:
    """Newton polar factor = the SVD's nearest rotation to ~1e-13, including sums that are
    reflections or nearly singular (large spreads; those go to the SVD itself)."""
    from ballcal.calibrate.combine import combine_svd, combine_svd_polar

    rng = np.random.default_rng(int(spread * 1000) + 1)
    r = _random_rotations(rng, (4000, 5), spread)
    np.testing.assert_allclose(combine_svd_polar(r), combine_svd(r), rtol=0, atol=1e-12)
    w = rng.uniform(0.1, 2.0, 5)
    np.testing.assert_allclose(combine_svd_polar(r, w), combine_svd(r, w), rtol=0, atol=1e-12)


def test_combine_svd_polar_shapes_and_degenerate_sums() -> None:
    from ballcal.calibrate.combine import combine_svd, combine_svd_polar
    from ballcal.calibrate.transforms import rot_z

    rng = np.random.default_rng(5)
    r = _random_rotations(rng, (3, 2, 4), 0.5)  # two leading dimensions
    np.testing.assert_allclose(combine_svd_polar(r), combine_svd(r), rtol=0, atol=1e-12)
    one = r[0, 0]  # no leading dimension: (K, 3, 3)
    np.testing.assert_allclose(combine_svd_polar(one), combine_svd(one), rtol=0, atol=1e-12)
    # opposite rotations about z: the sum is singular (rank 1); det-corrected SVD result
    pair = np.stack([rot_z(0.3), rot_z(0.3 + math.pi)])
    np.testing.assert_allclose(combine_svd_polar(pair), combine_svd(pair), rtol=0, atol=1e-12)
    # a reflection-valued sum: diag(1, 1, −1)-like mean of three rotations by π
    flips = np.stack([np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]), np.eye(3)])
    got = combine_svd_polar(flips)
    np.testing.assert_allclose(got, combine_svd(flips), rtol=0, atol=1e-12)
    assert np.linalg.det(got) == pytest.approx(1.0)
    # SoA views (what the MCS passes): same result as a contiguous copy
    soa = np.ascontiguousarray(r[0].transpose(2, 3, 1, 0))
    view = soa.transpose(3, 2, 0, 1)
    np.testing.assert_allclose(combine_svd_polar(view), combine_svd(r[0]), rtol=0, atol=1e-12)


def test_euler_mean_angles_is_what_combine_euler_averages() -> None:
    from ballcal.calibrate.combine import combine_euler, euler_mean_angles
    from ballcal.calibrate.transforms import rpy_angles

    r = _random_rotations(np.random.default_rng(8), (3000, 5), 1.0)
    mean = euler_mean_angles(rpy_angles(r))
    wrapped = mean.copy()
    wrapped[:, ::2] = np.remainder(mean[:, ::2] + math.pi, 2 * math.pi) - math.pi
    np.testing.assert_allclose(wrapped, rpy_angles(combine_euler(r)), rtol=0, atol=1e-12)


def test_fast_plan_gathers_are_views_for_independent_draws() -> None:
    """The renumbering makes every operand of the paper's set-up a slice (no copies),
    and the permuted noise gives back the reference's slot draws."""
    from ballcal.calibrate.mcs import _compile_plan, _make_plan, _plan_nominal

    plan = _make_plan(enumerate_paths(4, 0, 1), Sharing.INDEPENDENT)
    fp = _compile_plan(plan, _plan_nominal(plan, atlascar2_poses()))
    indices = [fp.derived_a, fp.derived_b, fp.first, *(i for step in fp.steps for i in step)]
    assert all(isinstance(i, slice) for i in indices)
    assert sorted(fp.slot_order.tolist()) == list(range(17))
    assert fp.angle_offset == (True, False, False)  # only φ has a nominal offset (eq. 17)


@pytest.mark.parametrize("reference", [False, True])
def test_rear_facing_sensor_angles_compared_on_the_circle(reference: bool) -> None:
    """A sensor facing backwards (φ = 179.4°) with σ = 0.05 rad scatters across ±180°. With
    one path 0→1 the path's φ is the nominal φ plus one N(0, σ) draw (eq. 21), so its mean
    is the nominal angle and its spread σ, exactly as for a forward-facing sensor; gain 0."""
    sigma, n = 0.05, 20_000
    phi = math.pi - 0.01
    poses = np.array([[0.3, -0.2, 0.1, phi, 0.0, 0.0], [0.0, 1.0, 0.0, 0.5, 0.0, 0.0]])
    res = run_mcs(
        poses, sigmas_rad=[sigma], n_samples=n, seed=5, paths=[(0, 1)], reference=reference
    )
    row = res.rows[0]
    d = (row.overall_mean[0] - phi + math.pi) % (2 * math.pi) - math.pi
    assert abs(d) < Z * sigma / math.sqrt(n)
    assert -math.pi <= row.overall_mean[0] < math.pi
    assert abs(row.std[0, 0] - sigma) < Z * se_std(sigma, n)
    assert abs(row.gain_pct[0]) < 100.0 * Z * se_std(sigma, n) / sigma
    assert abs(row.gain_euler_pct[0]) < 100.0 * Z * se_std(sigma, n) / sigma
    assert abs(row.gain_svd_pct[0]) < 100.0 * Z * se_std(sigma, n) / sigma
    assert relative_deviation_pct(row.overall_mean[0], phi, angle=True) < 1.0


def test_zero_truth_has_absolute_not_relative_deviation() -> None:
    """θ and ψ of atlascar2's F1 are 0: a relative deviation would read 100 % for any mean."""
    res = run_mcs(sigmas_rad=[0.05], n_samples=2_000, seed=1)
    out = row_to_dict(res.rows[0], res)
    theta = out["theta"]
    assert isinstance(theta, dict)
    assert theta["truth"] == 0.0
    assert theta["relative_deviation_pct"] is None
    assert theta["absolute_deviation"] == pytest.approx(abs(theta["overall_mean"]))
    assert math.isnan(relative_deviation_pct(0.01, 0.0))
    ty = out["ty"]
    assert isinstance(ty, dict) and ty["relative_deviation_pct"] is not None
