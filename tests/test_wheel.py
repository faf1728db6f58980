"""The wheel a user installs: rig presets and the shipped model resolve from site-packages.

Builds the wheel from a copy of this checkout without the network (``pip wheel --no-deps
--no-build-isolation --no-index``, using this venv's setuptools), checks its file list,
installs it with ``--no-deps`` into a temporary venv and runs that venv's ``ballcal`` from a
directory outside the checkout, so nothing can come from the repository's ``rigs/`` or
``detect/models/``. The temporary venv sees this venv's dependencies (numpy, mcap,
onnxruntime, ...) through a ``.pth`` line written after the install; a path added that way
is not scanned for ``.pth`` files, so this venv's editable ballcal hook never runs there.
(``venv --system-site-packages`` would not do: it exposes the base interpreter's packages,
not this venv's.)

Marked ``wheel``: ``pytest -m "not wheel"`` leaves it out. It skips itself when the build
cannot run offline (setuptools>=77, from the ``dev`` extra, or pip>=22.3 missing).
About 15 s.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
import venv
import zipfile
from importlib import metadata
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
PACKAGES = ("schemas", "capture", "detect", "calibrate", "replay")

pytestmark = pytest.mark.wheel


def _version(dist: str) -> tuple[int, ...]:
    try:
        v = metadata.version(dist)
    except metadata.PackageNotFoundError:
        return ()
    return tuple(int(x) for x in v.split(".")[:2] if x.isdigit())


def _run(cmd: list[str], cwd: Path, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["PIP_DISABLE_PIP_VERSION_CHECK"] = "1"
    env["PYTHONNOUSERSITE"] = "1"
    proc = subprocess.run(
        cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout, check=False
    )
    assert proc.returncode == 0, (
        f"{' '.join(cmd)} exited {proc.returncode}\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    )
    return proc


@pytest.fixture(scope="module")
def wheel_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    if _version("setuptools") < (77, 0):
        pytest.skip("offline wheel build needs setuptools>=77 in this venv (the dev extra)")
    if _version("pip") < (22, 3):
        pytest.skip("needs pip>=22.3 (pip --python)")
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    shutil.copytree(
        REPO,
        src,
        ignore=shutil.ignore_patterns(
            ".git", ".venv", ".typecheck", "build", "dist", "*.egg-info", "__pycache__", ".*_cache",
            "tests", "bench", "demo_out", "*.rrd", "*.mcap", "*.partial",
        ),
    )  # fmt: skip
    out = tmp / "dist"
    _run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
         "--no-index", "-q", "-w", str(out), str(src)],
        cwd=tmp,
    )  # fmt: skip
    (whl,) = out.glob("ballcal-*.whl")
    return whl


def test_wheel_contents(wheel_file: Path) -> None:
    names = set(zipfile.ZipFile(wheel_file).namelist())
    modules = {
        "ballcal/" + p.relative_to(REPO).as_posix()
        for pkg in PACKAGES
        for p in (REPO / pkg).rglob("*.py")
        if "__pycache__" not in p.parts
    }
    assert modules - names == set(), "modules missing: list their package in pyproject"
    rigs = {f"ballcal/replay/rigs/{p.name}" for p in (REPO / "rigs").glob("*.yaml")}
    assert rigs and rigs <= names
    assert {"ballcal/detect/models/ballnet.onnx", "ballcal/schemas/proto/ballcal.proto"} <= names
    assert "ballcal/schemas/rig.schema.json" in names  # docs/rig.md: for editors
    tops = {n.split("/")[0] for n in names}
    assert all(t == "ballcal" or t.endswith(".dist-info") for t in tops), tops  # one namespace
    subs = {n.split("/")[1] for n in names if n.startswith("ballcal/")}
    assert subs == set(PACKAGES), subs  # no rigs/, tests/ beside the packages
    meta = zipfile.ZipFile(wheel_file).read(
        next(n for n in names if n.endswith(".dist-info/METADATA"))
    )
    assert b"License-Expression: Apache-2.0" in meta


def test_installed_wheel_runs_outside_repo(wheel_file: Path, tmp_path: Path) -> None:
    env_dir = tmp_path / "venv"
    venv.EnvBuilder(with_pip=False).create(env_dir)
    bindir = env_dir / ("Scripts" if os.name == "nt" else "bin")
    py = bindir / "python"
    _run(
        [sys.executable, "-m", "pip", "--python", str(py), "install", "--no-deps",
         "--no-index", "-q", str(wheel_file)],
        cwd=tmp_path,
    )  # fmt: skip
    # Only now give the venv this venv's dependencies (pip above saw none of them).
    site = Path(
        _run(
            [str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
            cwd=tmp_path,
        ).stdout.strip()
    )
    deps = {sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]}
    (site / "zz_ballcal_test_deps.pth").write_text("\n".join(sorted(deps)) + "\n")

    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    where = _run(
        [str(py), "-c",
         "import ballcal.replay.presets as p; from ballcal import detect; print(p.RIGS_DIR);"
         "print(detect.default_model_path()); print(' '.join(p.preset_names()))"],
        cwd=elsewhere,
    ).stdout.split("\n")  # fmt: skip
    assert Path(where[0]) == site / "ballcal" / "replay" / "rigs"
    assert Path(where[1]) == site / "ballcal" / "detect" / "models" / "ballnet.onnx"
    assert "lab4" in where[2].split()

    ballcal = str(bindir / "ballcal")
    _run([ballcal, "simulate", "lab4", "-o", "x.mcap", "--frames", "5"], cwd=elsewhere)
    assert (elsewhere / "x.mcap").stat().st_size > 0
    demo = _run([ballcal, "demo", "--frames", "30", "--no-rrd"], cwd=elsewhere)
    assert "rig lab4" in demo.stdout + demo.stderr
