"""The design card's folders install under the one namespace moral_bench."""

import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
SETUPTOOLS = PYPROJECT["tool"]["setuptools"]


def _source_dir(package: str) -> Path:
    mapping = SETUPTOOLS["package-dir"]
    parts = package.split(".")
    for cut in range(len(parts), 0, -1):
        prefix = ".".join(parts[:cut])
        if prefix in mapping:
            return ROOT / mapping[prefix] / Path(*parts[cut:])
    raise AssertionError(f"{package} has no package-dir entry")


def test_every_package_folder_is_listed():
    listed = set(SETUPTOOLS["packages"])
    found = set()
    for top in SETUPTOOLS["package-dir"].values():
        for init in (ROOT / top).rglob("__init__.py"):
            rel = init.parent.relative_to(ROOT / top)
            prefix = next(k for k, v in SETUPTOOLS["package-dir"].items() if v == top)
            found.add(".".join([prefix, *rel.parts]))
    assert found == listed, (
        f"pyproject packages out of date: missing {found - listed}, stale {listed - found}"
    )
    for package in listed:
        assert (_source_dir(package) / "__init__.py").exists()


def test_imports_resolve_to_the_mapped_folders():
    import moral_bench.baselines
    import moral_bench.builders
    import moral_bench.judges
    import moral_bench.leaderboard

    assert Path(moral_bench.builders.__file__).parent == ROOT / "builders"
    assert Path(moral_bench.judges.__file__).parent == ROOT / "judges"


def test_no_top_level_builders_module_is_installed(tmp_path):
    # Run outside the repository so only site-packages (and the editable finder) are seen.
    probe = "import importlib.util as u; print([n for n in ('builders', 'judges', 'baselines', 'leaderboard', 'schemas') if u.find_spec(n)])"
    out = subprocess.run(
        [sys.executable, "-c", probe], cwd=tmp_path, capture_output=True, text=True, check=True
    )
    assert out.stdout.strip() == "[]"


@pytest.mark.slow
def test_wheel_holds_only_the_moral_bench_namespace(tmp_path):
    # Build from a copy: setuptools writes build/ and *.egg-info/ next to the sources it builds.
    source = tmp_path / "src"
    skip = shutil.ignore_patterns(
        ".git", ".venv", "build", "*.egg-info", "demo-out", "__pycache__", ".*_cache"
    )
    shutil.copytree(ROOT, source, ignore=skip)
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "-q",
            "-w",
            str(tmp_path),
            str(source),
        ],
        check=True,
        capture_output=True,
    )
    (wheel,) = tmp_path.glob("moral_bench-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    tops = {name.split("/")[0] for name in names}
    assert tops == {"moral_bench", next(t for t in tops if t.endswith(".dist-info"))}
    assert "moral_bench/builders/__init__.py" in names
    assert "moral_bench/schemas/__init__.py" in names
    # Package data: every schema, the rubric and the paper's values ship in the wheel.
    for data in [
        *(ROOT / "schemas").glob("*.json"),
        ROOT / "judges/rubric_v1.json",
        ROOT / "leaderboard/paper_results.json",
        *(ROOT / "leaderboard/viewer/assets").iterdir(),  # the viewer's script and stylesheets
        *(ROOT / "judges/assets").iterdir(),  # the rating page's script and stylesheet
    ]:
        assert f"moral_bench/{data.relative_to(ROOT)}" in names, data
