"""``ballcal mcs``: Monte Carlo uncertainty propagation of the multi-pairwise gain (paper §4).

With no options it runs the paper's Table 4 set-up: ATLASCAR2 poses (eq. 17/18),
target sensor 1, all paths, Gaussian noise, the 12 input uncertainties of
section 4, 10⁵ samples per path. See ``docs/mcs.md``.

Pose files (``--poses FILE``) list the NON-reference sensors, one per row,
relative to the reference: CSV with a header, or YAML/JSON (a list of mappings,
or ``{sensors: [...]}``). Columns: optional ``name``; ``x_m``, ``y_m``, ``z_m``
(or ``x``, ``y``, ``z``, metres); and one angle triple with its unit in the
name: ``phi_deg, theta_deg, psi_deg`` (or ``_rad``) in the paper's eq. 10
convention R = rotz(φ)·roty(θ)·rotx(ψ) — φ is about z — or the ROS names
``roll_deg, pitch_deg, yaw_deg`` (or ``_rad``) with roll = ψ (about x),
pitch = θ, yaw = φ (about z).
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import math
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from ballcal.replay.cli import EXIT_OK
from ballcal.replay.cliopts import add_json, add_rrd, json_to_stdout, write_json
from ballcal.replay.errors import ReplayError

Array = npt.NDArray[np.float64]

_ANGLE_SETS: tuple[tuple[tuple[str, str, str], str, bool], ...] = (
    (("phi", "theta", "psi"), "deg", False),
    (("phi", "theta", "psi"), "rad", False),
    (("yaw", "pitch", "roll"), "deg", True),
    (("yaw", "pitch", "roll"), "rad", True),
)


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool):
        raise ReplayError(f"{where}: expected a number, got {value!r}")
    if isinstance(value, str):
        try:
            value = float(value.strip())
        except ValueError:
            raise ReplayError(f"{where}: expected a number, got {value!r}") from None
    if not isinstance(value, int | float) or not math.isfinite(float(value)):
        raise ReplayError(f"{where}: expected a finite number, got {value!r}")
    return float(value)


def _pose_row(row: Mapping[str, Any], where: str) -> tuple[str | None, list[float]]:
    keys = {str(k).strip(): v for k, v in row.items() if k is not None}
    known = {"name", "x", "y", "z", "x_m", "y_m", "z_m"} | {
        f"{n}_{unit}" for names, unit, _ in _ANGLE_SETS for n in names
    }
    unknown = sorted(k for k in keys if k not in known)
    if unknown:
        raise ReplayError(
            f"{where}: unknown field(s) {', '.join(unknown)}; expected name, x_m, y_m, z_m and "
            "one angle set (phi/theta/psi or roll/pitch/yaw, _deg or _rad)"
        )
    given_sets = [
        f"{names[0]}/{names[1]}/{names[2]}_{unit}"
        for names, unit, _ in _ANGLE_SETS
        if any(f"{n}_{unit}" in keys and keys[f"{n}_{unit}"] not in (None, "") for n in names)
    ]
    if len(given_sets) > 1:
        raise ReplayError(
            f"{where}: expected one angle set, got {', '.join(given_sets)} (which one is meant?)"
        )
    xyz = []
    for axis in ("x", "y", "z"):
        key = f"{axis}_m" if f"{axis}_m" in keys else axis
        if key not in keys or keys[key] in (None, ""):
            raise ReplayError(f"{where}: missing field {axis}_m (translation in metres)")
        xyz.append(_number(keys[key], f"{where}: {key}"))
    for names, unit, _ros in _ANGLE_SETS:
        cols = [f"{n}_{unit}" for n in names]
        present = [c for c in cols if c in keys and keys[c] not in (None, "")]
        if not present:
            continue
        missing = [c for c in cols if c not in present]
        if missing:
            raise ReplayError(
                f"{where}: missing field {', '.join(missing)} (have {', '.join(present)})"
            )
        vals = [_number(keys[c], f"{where}: {c}") for c in cols]
        if unit == "deg":
            vals = [math.radians(v) for v in vals]
        name = keys.get("name")
        return (None if name in (None, "") else str(name)), [*xyz, *vals]
    raise ReplayError(
        f"{where}: missing angle fields: expected phi_deg, theta_deg, psi_deg (eq. 10, φ about z) "
        "or roll_deg, pitch_deg, yaw_deg (or the same with _rad)"
    )


def load_pose_file(path: str | Path) -> tuple[list[str | None], Array]:
    """Names and (N−1, 6) poses ``(x_m, y_m, z_m, φ, θ, ψ)`` (rad) of the non-reference sensors."""
    import yaml

    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ReplayError(f"{p}: pose file not found") from None
    except OSError as exc:
        raise ReplayError(f"{p}: cannot read pose file: {exc.strerror}") from None
    rows: list[Mapping[str, Any]]
    if p.suffix.lower() in (".yaml", ".yml", ".json"):
        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise ReplayError(f"{p}: not valid YAML/JSON: {exc}") from None
        if isinstance(data, Mapping) and "sensors" in data:
            data = data["sensors"]
        if not isinstance(data, list) or not all(isinstance(r, Mapping) for r in data):
            raise ReplayError(f"{p}: expected a list of pose mappings (or sensors: [...])")
        rows = data
    else:
        reader = csv.DictReader(line for line in text.splitlines() if not line.startswith("#"))
        rows = list(reader)
    names: list[str | None] = []
    poses: list[list[float]] = []
    for i, row in enumerate(rows):
        name, pose = _pose_row(row, f"{p}: row {i + 1}")
        names.append(name)
        poses.append(pose)
    if len(poses) < 2:
        raise ReplayError(
            f"{p}: expected poses of at least 2 non-reference sensors (3 sensors in all), "
            f"got {len(poses)}"
        )
    return names, np.array(poses, dtype=np.float64)


def poses_from_rig(path: str | Path) -> tuple[list[str], Array]:
    """Names (reference first) and (N−1, 6) poses of the rig's non-reference sensors."""
    from ballcal.calibrate.transforms import to_xyz_rpy
    from ballcal.schemas.rig import load_rig

    rig = load_rig(path)
    names = [rig.reference]
    poses = []
    for s in rig.sensors:
        if s.name == rig.reference:
            continue
        if s.ref_from_sensor is None:
            raise ReplayError(
                f"{path}: sensor {s.name!r} has no ref_from_sensor pose; MCS needs the nominal "
                "pose of every sensor relative to the reference"
            )
        xyz_rpy = to_xyz_rpy(s.ref_from_sensor.matrix)
        names.append(s.name)
        poses.append(xyz_rpy)
    if len(poses) < 2:
        raise ReplayError(f"{path}: expected at least 3 sensors, got {len(poses) + 1}")
    return names, np.array(poses, dtype=np.float64)


def _floats(text: str, option: str) -> list[float]:
    try:
        return [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise ReplayError(f"{option}: expected comma-separated numbers, got {text!r}") from None


def _resolve_target(target: str, names: Sequence[str]) -> int:
    if target in names:
        index = list(names).index(target)
    else:
        try:
            index = int(target)
        except ValueError:
            raise ReplayError(
                f"--target {target!r}: expected a sensor index or one of {', '.join(names)}"
            ) from None
    if index == 0:
        raise ReplayError(
            f"--target {target!r} is the reference sensor ({names[0]}); expected another sensor "
            f"(1..{len(names) - 1} or {', '.join(names[1:])})"
        )
    if not 0 < index < len(names):
        raise ReplayError(
            f"--target {target!r}: expected a sensor index in 1..{len(names) - 1} "
            f"or one of {', '.join(names[1:])}"
        )
    return index


def _fmt_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(header)]
    lines = ["  ".join(h.rjust(w) for h, w in zip(header, widths, strict=True))]
    lines += ["  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)) for r in rows]
    return "\n".join(lines)


def _scale(var: int) -> float:
    return 180.0 / math.pi if var < 3 else 1.0


def _print(result: Any, names: Sequence[str], detail: float, show: Sequence[str]) -> None:
    from ballcal.calibrate.mcs import VARIABLES, absolute_deviation, relative_deviation_pct

    unit = ["°", "°", "°", "m", "m", "m"]
    paths = [" ".join(names[i] if i < len(names) else str(i) for i in p) for p in result.paths]
    print(f"paths 0 -> {result.target} (k order): " + " | ".join(paths))
    print(
        f"pdf {result.pdf.value}, sharing {result.sharing.value}, "
        f"{result.rows[0].n_samples} samples per path, seed {result.seed}"
    )
    row = min(result.rows, key=lambda r: abs(r.sigma_rad - detail))
    ks = [f"k={k}" for k in range(len(result.paths))]
    print(f"\nTable 2: mean per path (input σ = {row.sigma_rad:g} rad / {row.sigma_m:g} m)")
    t2 = []
    for v, name in enumerate(VARIABLES):
        s = _scale(v)
        t2.append(
            [
                f"{name} ({unit[v]})",
                f"{result.truth[v] * s:.4f}",
                *[f"{x * s:.4f}" for x in row.mean[:, v]],
                f"{row.overall_mean[v] * s:.4f}",
            ]
        )
    print(_fmt_table(["", "truth", *ks, "overall"], t2))
    print(
        "\nTable 3: standard deviation per path and σ_M (eq. 22); measured std of the combination"
    )
    t3 = []
    for v, name in enumerate(VARIABLES):
        s = _scale(v)
        t3.append(
            [
                f"{name} ({unit[v]})",
                *[f"{x * s:.4f}" for x in row.std[:, v]],
                f"{row.sigma_eq22[v] * s:.4f}",
                f"{row.std_svd[v] * s:.4f}",
                f"{row.std_euler[v] * s:.4f}",
            ]
        )
    print(_fmt_table(["", *ks, "σ_M eq22", "std SVD", "std Euler"], t3))
    idx = [VARIABLES.index(v) for v in show]
    header = ["σ_R (°)", "σ_t (m)"]
    for i in idx:
        u = unit[i]
        header += [f"{VARIABLES[i]}̄ ({u})", f"Δr {VARIABLES[i]}", f"σ_M {VARIABLES[i]} ({u})"]
    header += [f"G {VARIABLES[i]}" for i in idx]
    header += [f"G {VARIABLES[i]} SVD" for i in idx] + [f"G {VARIABLES[i]} Euler" for i in idx]
    t4 = []
    for r in result.rows:
        line = [f"{math.degrees(r.sigma_rad):.1f}", f"{r.sigma_m:g}"]
        for i in idx:
            s = _scale(i)
            mean_i, truth_i, is_angle = r.overall_mean[i], result.truth[i], i < 3
            pct = relative_deviation_pct(mean_i, truth_i, angle=is_angle)
            # A truth of 0 has no relative deviation: the absolute one, in the column's unit.
            rel = (
                f"{pct:.1f}%"
                if math.isfinite(pct)
                else f"±{absolute_deviation(mean_i, truth_i, angle=is_angle) * s:.3g}"
            )
            line += [f"{r.overall_mean[i] * s:.3f}", rel, f"{r.sigma_eq22[i] * s:.4f}"]
        line += [f"{r.gain_pct[i]:.1f}%" for i in idx]
        line += [f"{r.gain_svd_pct[i]:.1f}%" for i in idx]
        line += [f"{r.gain_euler_pct[i]:.1f}%" for i in idx]
        t4.append(line)
    label = {
        ("gaussian", 5): "Table 4",
        ("gaussian", 3): "Table 5",
        ("uniform-width", 5): "Table 6",
    }
    which = label.get((result.pdf.value, len(result.paths)), "Tables 4-6 layout")
    print(f"\n{which}: gain per input uncertainty (eq. 23 from σ_M; measured SVD / Euler)")
    print(_fmt_table(header, t4))


def _write_csv(path: str, result: Any) -> None:
    from ballcal.calibrate.mcs import UNITS, VARIABLES

    k = len(result.paths)
    header = ["pdf", "sigma_rad", "sigma_m", "variable", "unit", "truth"]
    header += [f"mean_k{i}" for i in range(k)] + [f"std_k{i}" for i in range(k)]
    header += ["overall_mean", "sigma_M_eq22", "gain_pct", "std_svd", "std_euler"]
    header += ["gain_measured_svd_pct", "gain_measured_euler_pct"]
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(header)
        for r in result.rows:
            for v, name in enumerate(VARIABLES):
                w.writerow(
                    [
                        r.pdf.value,
                        r.sigma_rad,
                        r.sigma_m,
                        name,
                        UNITS[name],
                        result.truth[v],
                        *r.mean[:, v],
                        *r.std[:, v],
                        r.overall_mean[v],
                        r.sigma_eq22[v],
                        r.gain_pct[v],
                        r.std_svd[v],
                        r.std_euler[v],
                        r.gain_svd_pct[v],
                        r.gain_euler_pct[v],
                    ]
                )


def _mcs(args: argparse.Namespace) -> int:
    from ballcal.calibrate.mcs import (
        ATLASCAR2_TZ3_EQ17_M,
        PAPER_SIGMAS,
        VARIABLES,
        atlascar2_poses,
        row_to_dict,
        run_mcs,
    )
    from ballcal.calibrate.paths import select_paths
    from ballcal.replay.paths import check_output

    for option, out in (
        ("--json", None if json_to_stdout(args.json) else args.json),
        ("--csv", args.csv),
        ("--png", args.png),
        ("--rrd", args.rrd),
    ):
        if out is not None:
            check_output(out, args.poses, args.rig, option=option)

    if args.rig is not None and args.poses not in (None, "atlascar2"):
        raise ReplayError("--rig and --poses: expected one source of nominal poses, got both")
    if args.rig is not None:
        names, poses = poses_from_rig(args.rig)
    elif args.poses in (None, "atlascar2"):
        poses = atlascar2_poses()
        names = ["F0", "F1", "F2", "F3"]
    elif args.poses == "atlascar2-eq17":
        poses = atlascar2_poses(ATLASCAR2_TZ3_EQ17_M)
        names = ["F0", "F1", "F2", "F3"]
    else:
        file_names, poses = load_pose_file(args.poses)
        names = ["ref"] + [n or f"s{i + 1}" for i, n in enumerate(file_names)]
    target = _resolve_target(str(args.target), names)
    sig = list(PAPER_SIGMAS) if args.sigmas is None else _floats(args.sigmas, "--sigmas")
    sig_rad = None if args.sigmas_rad is None else _floats(args.sigmas_rad, "--sigmas-rad")
    sig_m = None if args.sigmas_m is None else _floats(args.sigmas_m, "--sigmas-m")
    if args.sigmas is None:  # one of --sigmas-rad / --sigmas-m alone sets both
        sig = sig_rad or sig_m or sig
    sig_rad = sig if sig_rad is None else sig_rad
    sig_m = sig if sig_m is None else sig_m
    for v in args.show.split(","):
        if v not in VARIABLES:
            raise ReplayError(f"--show {v!r}: expected variables from {', '.join(VARIABLES)}")
    if args.samples < 2:
        raise ReplayError(f"--samples: expected at least 2, got {args.samples}")
    strategy = args.paths
    if args.max_length is not None:
        if args.paths != "all":
            raise ReplayError("--paths and --max-length: give one of them")
        strategy = f"max-length:{args.max_length}"
    paths = select_paths(strategy, poses.shape[0] + 1, 0, target)
    result = run_mcs(
        poses,
        target=target,
        sigmas_rad=sig_rad,
        sigmas_m=sig_m,
        pdf=args.pdf,
        n_samples=args.samples,
        seed=args.seed,
        paths=paths,
        sharing=args.sharing,
    )
    to_stdout = json_to_stdout(args.json)
    if to_stdout:  # the JSON rows on stdout, the tables on stderr
        with contextlib.redirect_stdout(sys.stderr):
            _print(result, names, args.detail_sigma, args.show.split(","))
    else:
        _print(result, names, args.detail_sigma, args.show.split(","))
    report = sys.stderr if to_stdout else sys.stdout
    if args.json is not None:
        write_json(args.json, [row_to_dict(r, result) for r in result.rows], indent=1)
        if not to_stdout:
            print(f"\nwrote {args.json}")
    if args.csv is not None:
        _write_csv(args.csv, result)
        print(f"wrote {args.csv}", file=report)
    image = None
    if args.png is not None or args.rrd is not None:
        from ballcal.calibrate.mcs_plot import figure7

        image = figure7(result, args.show.split(","))
    if args.png is not None and image is not None:
        import cv2

        if not cv2.imwrite(args.png, image):
            raise ReplayError(f"{args.png}: cannot write PNG (check the folder and extension)")
        print(f"wrote {args.png}", file=report)
    if args.rrd is not None:
        from ballcal.calibrate.mcs_plot import log_rerun

        log_rerun(result, args.rrd, image_bgr=image)
        print(f"wrote {args.rrd}", file=report)
    return EXIT_OK


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``ballcal mcs``."""
    p = sub.add_parser(
        "mcs",
        help="Monte Carlo uncertainty propagation and multi-pairwise gain (paper section 4)",
        description=(
            "Propagate noise on pairwise transforms (eq. 21) along the transformation paths "
            "from the reference to a target sensor and report Tables 2-6 of Santos et al. 2020: "
            "per-path means and standard deviations, sigma_M (eq. 22), the gain (eq. 23) and "
            "the gain measured by combining the sampled paths (SVD and Euler mean). With no "
            "options: the paper's Table 4 set-up."
        ),
    )
    src = p.add_argument_group("nominal poses")
    src.add_argument(
        "--poses",
        default=None,
        metavar="FILE|atlascar2|atlascar2-eq17",
        help="pose file (CSV/YAML, see docs/mcs.md) of the non-reference sensors; 'atlascar2' "
        "(default: eq. 17 with t_z3 = 0.05 m as eq. 18) or 'atlascar2-eq17' (t_z3 = 0.50 m)",
    )
    src.add_argument("--rig", default=None, metavar="RIG.yaml", help="take the poses from a rig")
    p.add_argument(
        "--target", default="1", help="target sensor: index or name (default 1; not the reference)"
    )
    p.add_argument(
        "--pdf",
        choices=["gaussian", "uniform", "uniform-width"],
        default="gaussian",
        help="noise distribution of eq. 21: gaussian with standard deviation sigma, uniform "
        "with standard deviation sigma (half-width sigma*sqrt(3)), or uniform-width "
        "(sigma is the interval's width: the reading under which Table 6 reproduces)",
    )
    p.add_argument(
        "--sigmas",
        default=None,
        metavar="S1,S2,...",
        help="input uncertainties, same number in rad and m (default: the paper's 12)",
    )
    p.add_argument("--sigmas-rad", default=None, metavar="LIST", help="angle sigmas (rad)")
    p.add_argument("--sigmas-m", default=None, metavar="LIST", help="translation sigmas (m)")
    p.add_argument("--samples", type=int, default=100_000, help="samples per path (default 1e5)")
    p.add_argument("--seed", type=int, default=0, help="random seed of the samples (default 0)")
    p.add_argument(
        "--paths",
        default="all",
        help="path strategy as in calibrate (all, max-length:L, length2, direct, longest, "
        "n-length3; default all)",
    )
    p.add_argument("--max-length", type=int, default=None, help="all paths of length <= L")
    p.add_argument(
        "--sharing",
        choices=["independent", "shared", "pairwise"],
        default="independent",
        help="independent: every path has its own noise draws (the paper, eq. 22); shared: each "
        "derived pairwise transform is drawn once per sample and reused by every path through "
        "it; pairwise: each pairwise transform is measured once with its own eq. 21 noise and "
        "reused (a real calibration)",
    )
    p.add_argument(
        "--detail-sigma",
        type=float,
        default=0.1,
        help="input sigma whose Tables 2 and 3 are printed (nearest row; default 0.1)",
    )
    p.add_argument(
        "--show",
        default="phi,ty",
        metavar="VARS",
        help="comma-separated variables of the gain table and plot (default phi,ty)",
    )
    add_json(p, "one row per input uncertainty (see docs/mcs.md)")
    p.add_argument("--csv", default=None, metavar="FILE", help="write the gain rows as CSV to FILE")
    p.add_argument("--png", default=None, metavar="FILE", help="Figure 7: gain vs input sigma")
    add_rrd(p, "write a Rerun recording of the gains (Figure 7)")
    p.set_defaults(handler=_mcs)
