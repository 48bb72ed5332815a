"""The package as people install it: the wheel and the sdist build, pass ``twine check --strict``, the wheel installs
into a fresh environment whose console scripts run a smoke job, and the sdist's own tests run."""

import os
import subprocess
import sys
import sysconfig
import tarfile
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _pyproject() -> dict:
    tomllib = pytest.importorskip("tomllib", reason="Python >= 3.11 reads TOML")
    return tomllib.loads((ROOT / "pyproject.toml").read_text())


def _run(*args, cwd=None, env=None, timeout=600):
    out = subprocess.run(list(map(str, args)), capture_output=True, text=True, cwd=cwd, env=env, timeout=timeout)
    assert out.returncode == 0, f"{args}: {out.stdout[-2000:]}\n{out.stderr[-3000:]}"
    return out.stdout


def test_the_packages_listed_are_the_packages_in_the_tree():
    listed = set(_pyproject()["tool"]["setuptools"]["packages"])
    found = {".".join(p.parent.relative_to(ROOT).parts) for p in (ROOT / "pebc_torchrl").rglob("__init__.py")}
    assert listed == found | {"pebc_torchrl.recipes"}


@pytest.fixture(scope="module")
def dist(tmp_path_factory):
    pytest.importorskip("build", reason="the dev extra (pip install -e '.[dev]') builds the package")
    out = tmp_path_factory.mktemp("dist")
    _run(sys.executable, "-m", "build", "--no-isolation", "--outdir", out, ROOT, timeout=900)
    return out


@pytest.mark.slow
def test_the_wheel_installs_and_its_console_scripts_run_a_smoke_job(dist, tmp_path):
    wheel = next(dist.glob("*.whl"))
    names = zipfile.ZipFile(wheel).namelist()
    assert "pebc_torchrl/recipes/train.py" in names and not any(n.startswith(("tests/", "benchmarks/")) for n in names)
    _run(sys.executable, "-m", "twine", "check", "--strict", *dist.iterdir())
    venv = tmp_path / "venv"  # a fresh environment; its dependencies (torch, torchrl...) are this one's, after its own
    _run(sys.executable, "-m", "venv", venv)
    python, bin_dir = venv / "bin" / "python", venv / "bin"
    site = _run(python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])").strip()
    Path(site, "dependencies.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    _run(python, "-m", "pip", "install", "--no-deps", "--no-index", "--force-reinstall", wheel)
    env = {**os.environ, "PEBC_CACHE": str(tmp_path / "cache")}
    here = _run(
        python,
        "-c",
        "import pebc_torchrl, sys; print(pebc_torchrl.__file__, pebc_torchrl.__version__)",
        cwd=tmp_path,
        env=env,
    )
    from pebc_torchrl.version import __version__

    assert here.split()[0].startswith(str(venv)) and here.split()[1] == __version__  # the wheel's, not the tree's
    data = tmp_path / "ds"
    _run(
        bin_dir / "pebc-build-dataset",
        "--mixture",
        "random=1",
        "--sweeps",
        "1",
        "--scenes",
        "2",
        "--num-actions",
        "8",
        "--out",
        data,
        "--cache",
        tmp_path / "il",
        cwd=tmp_path,
        env=env,
    )
    _run(
        bin_dir / "pebc-train",
        "--preset",
        "smoke",
        "--dataset",
        data,
        "--steps",
        "3",
        "--out",
        tmp_path / "runs",
        "--run-name",
        "smoke",
        "--no-final-eval",
        cwd=tmp_path,
        env=env,
    )
    assert (tmp_path / "runs" / "smoke" / "checkpoint.pt").is_file()
    assert "pebc-train" in _run(python, "-m", "pebc_torchrl", cwd=tmp_path, env=env)


@pytest.mark.slow
def test_the_sdists_own_tests_run(dist, tmp_path):
    sdist = next(dist.glob("*.tar.gz"))
    with tarfile.open(sdist) as archive:
        archive.extractall(tmp_path, filter="data")
    (tree,) = tmp_path.iterdir()
    for needed in ("tests/conftest.py", "tests/support.py", "conftest.py", "recipes/train.py", "benchmarks/results"):
        assert (tree / needed).exists(), needed
    _run(
        sys.executable,
        "-m",
        "pytest",
        "-q",
        "-p",
        "no:xdist",
        "-o",
        "addopts=",
        "tests/test_vocabulary.py",
        "tests/objectives/test_pebc.py",
        cwd=tree,
        timeout=900,
    )
