"""Synthetic ball-centre tracks from known sensor poses (for tests and benchmarks).

The ball follows a 3D Lissajous curve in front of the reference sensor; each
sensor observes it in its own frame (``sensor_from_ref · p``) plus seeded
Gaussian noise, optional gross outliers, and optional per-sensor visibility.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import numpy.typing as npt

from ballcal.calibrate.joint import DEPTH_CAP_GAIN
from ballcal.calibrate.tracks import CentreTrack
from ballcal.calibrate.transforms import apply, invert

Array = npt.NDArray[np.float64]


def lissajous_m(
    t_s: npt.ArrayLike,
    centre_m: tuple[float, float, float] = (0.0, 0.0, 2.5),
    amplitude_m: tuple[float, float, float] = (0.9, 0.6, 0.7),
) -> Array:
    """(N, 3) ball centres in metres, reference frame, at times ``t_s`` (seconds)."""
    t = np.asarray(t_s, dtype=np.float64)
    c = np.asarray(centre_m)
    a = np.asarray(amplitude_m)
    phase = np.stack([np.sin(0.31 * t), np.sin(0.53 * t + 0.7), np.sin(0.23 * t + 1.9)], axis=-1)
    return np.asarray(c + a * phase, dtype=np.float64)


def simulate_tracks(
    ref_from_sensor: Mapping[str, Array],
    *,
    n_points: int = 100,
    noise_m: float | Mapping[str, float] = 0.005,
    outlier_fraction: float = 0.0,
    outlier_m: float = 0.25,
    period_ns: int = 100_000_000,
    rates_hz: Mapping[str, float] | None = None,
    stamp_jitter_ns: int = 0,
    visible: Mapping[str, npt.NDArray[np.bool_]] | None = None,
    with_covariances: bool = True,
    seed: int = 0,
) -> tuple[dict[str, CentreTrack], Array]:
    """Tracks for every sensor of ``ref_from_sensor`` (name → (4, 4), reference = identity).

    Samples every ``period_ns`` (``rates_hz[name]``: that sensor samples at its
    own rate over the same duration, starting at the same instant — visibility
    masks then do not apply to it); ``stamp_jitter_ns`` adds uniform jitter per
    sensor sample (to exercise association). ``noise_m``: isotropic std per
    axis in metres (per sensor if a mapping); ``outlier_fraction`` of each
    sensor's samples get an extra random offset of norm ``outlier_m``.
    ``visible[name]``: (n_points,) mask of samples that sensor sees.
    Returns (tracks, (n_points, 3) true centres in the reference frame).
    """
    rng = np.random.default_rng(seed)
    base_stamps = np.arange(n_points, dtype=np.int64) * period_ns + 1_000_000_000
    truth = lissajous_m(base_stamps * 1e-9 * 10.0)
    tracks: dict[str, CentreTrack] = {}
    for name, pose in ref_from_sensor.items():
        sigma = float(noise_m[name] if isinstance(noise_m, Mapping) else noise_m)
        stamps, n_s, true_here = base_stamps, n_points, truth
        if rates_hz is not None and name in rates_hz:
            step = 1e9 / rates_hz[name]
            n_s = int(np.floor(n_points * period_ns / step))
            stamps = np.round(np.arange(n_s) * step).astype(np.int64) + 1_000_000_000
            true_here = lissajous_m(stamps * 1e-9 * 10.0)
        local = apply(invert(pose), true_here) + rng.normal(scale=sigma, size=true_here.shape)
        n_out = round(outlier_fraction * n_s)
        if n_out:
            idx = rng.choice(n_s, size=n_out, replace=False)
            d = rng.normal(size=(n_out, 3))
            local[idx] += outlier_m * d / np.linalg.norm(d, axis=1, keepdims=True)
        st = stamps.copy()
        if stamp_jitter_ns:
            st = st + rng.integers(-stamp_jitter_ns, stamp_jitter_ns + 1, size=n_s)
        keep = (
            visible[name]
            if visible is not None and name in visible and n_s == n_points
            else np.ones(n_s, dtype=bool)
        )
        cov = np.broadcast_to(np.eye(3) * max(sigma, 1e-6) ** 2, (n_s, 3, 3))
        tracks[name] = CentreTrack(
            sensor=name,
            stamps_ns=st[keep],
            centres_m=local[keep],
            covariances_m2=np.array(cov[keep]) if with_covariances else None,
            frame_index=np.arange(n_s, dtype=np.int64)[keep],
        )
    return tracks, truth


def simulate_rig_tracks(
    ref_from_sensor: Mapping[str, Array],
    *,
    depth_sensors: tuple[str, ...] = (),
    n_points: int = 300,
    period_ns: int = 33_333_333,
    bearing_sigma_rad: float = 1e-4,
    range_sigma_rel: float = 0.004,
    depth_sigma_m: float = 0.002,
    detector_radius_m: float = 0.12,
    radius_scale: float = 1.0,
    depth_scale: Mapping[str, float] | None = None,
    depth_cap_gain: float = DEPTH_CAP_GAIN,
    clock_offset_ns: Mapping[str, int] | None = None,
    visible: Mapping[str, npt.NDArray[np.bool_]] | None = None,
    centre_m: tuple[float, float, float] = (0.0, 0.0, 3.5),
    amplitude_m: tuple[float, float, float] = (1.0, 0.6, 1.0),
    speed: float = 1.5,
    seed: int = 0,
) -> tuple[dict[str, CentreTrack], Array, npt.NDArray[np.int64]]:
    """Tracks with the anisotropic noise of real detections (for the joint solve's tests).

    Each sensor sees the ball (Lissajous curve in the reference frame) with Gaussian
    noise of ``bearing_sigma_rad`` across the line of sight and, along it,
    ``range_sigma_rel`` × range (cameras: size-based range) or ``depth_sigma_m``
    (``depth_sensors``); each track carries that covariance. Faults: the true ball
    radius is ``radius_scale`` × ``detector_radius_m`` (camera centres come out
    1/radius_scale as far, depth centres ``r₀ − r`` farther); ``depth_scale[name]``
    scales a depth sensor's surface range; a depth sensor's centre is pulled
    ``depth_cap_gain`` × (k·r − r₀) nearer, as ballcal's sphere fit of radius r₀ on a cap
    of radius k·r is (:data:`calibrate.joint.DEPTH_CAP_GAIN`); ``clock_offset_ns[name]``
    is added to its stamps (stamp = true time + offset). ``visible[name]``: (n_points,) mask.
    Returns (tracks, (n_points, 3) true centres in the reference frame, (n_points,)
    true times in ns).
    """
    rng = np.random.default_rng(seed)
    t_ns = np.arange(n_points, dtype=np.int64) * period_ns + 1_000_000_000
    truth = lissajous_m(t_ns * 1e-9 * speed, centre_m, amplitude_m)
    tracks: dict[str, CentreTrack] = {}
    r0 = detector_radius_m
    r_true = radius_scale * r0
    for name, pose in ref_from_sensor.items():
        p = apply(invert(pose), truth)
        d = np.linalg.norm(p, axis=1)
        u = p / d[:, None]
        if name in depth_sensors:
            k = float((depth_scale or {}).get(name, 1.0))
            rng_meas = k * (d - r_true) + r0 - depth_cap_gain * (k * r_true - r0)
            sig_r = np.full(n_points, depth_sigma_m)
        else:
            rng_meas = d / radius_scale
            sig_r = range_sigma_rel * rng_meas
        sig_l = bearing_sigma_rad * rng_meas
        # orthonormal basis per point: u and two perpendiculars
        a = np.where(np.abs(u[:, :1]) < 0.9, np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]]))
        e1 = np.cross(u, a)
        e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
        e2 = np.cross(u, e1)
        noise = (
            u * (sig_r * rng.normal(size=n_points))[:, None]
            + e1 * (sig_l * rng.normal(size=n_points))[:, None]
            + e2 * (sig_l * rng.normal(size=n_points))[:, None]
        )
        centres = u * rng_meas[:, None] + noise
        cov = (
            np.einsum("ni,nj->nij", u, u) * (sig_r**2)[:, None, None]
            + (np.einsum("ni,nj->nij", e1, e1) + np.einsum("ni,nj->nij", e2, e2))
            * (sig_l**2)[:, None, None]
        )
        keep = visible[name] if visible is not None and name in visible else np.ones(n_points, bool)
        off = int((clock_offset_ns or {}).get(name, 0))
        tracks[name] = CentreTrack(
            sensor=name,
            stamps_ns=t_ns[keep] + off,
            centres_m=centres[keep],
            covariances_m2=cov[keep],
        )
    return tracks, truth, t_ns
