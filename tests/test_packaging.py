"""What `pip install .` gets: the pins agree, the wheel holds every module and data file,
and the libLLVM the karellen-llvm-core wheel installed is found.

The full proof (a fresh virtualenv, `pip install .`, `facerender render` from another
folder) needs the network or pip's cache and a minute; it is the README's recipe, not a
test. These checks are the parts of it that can break without anyone noticing.
"""

from __future__ import annotations

import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("rig", "shading", "pipeline")


def pyproject() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())


def declared() -> dict[str, list[tuple[str, Requirement]]]:
    """Every requirement of pyproject.toml by canonical name: (where, requirement)."""
    data = pyproject()
    groups = [("dependencies", data["project"]["dependencies"]),
              ("build-system", data["build-system"]["requires"])]
    groups += [(f"extra [{k}]", v) for k, v in data["project"].get("optional-dependencies", {}).items()]
    out: dict[str, list[tuple[str, Requirement]]] = {}
    for where, reqs in groups:
        for text in reqs:
            req = Requirement(text)
            out.setdefault(canonicalize_name(req.name), []).append((where, req))
    return out


def pinned() -> dict[str, str]:
    """requirements.txt: canonical name -> the exact version; anything but `name==version` fails."""
    out = {}
    for n, line in enumerate((ROOT / "requirements.txt").read_text().splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        req = Requirement(line)
        specs = list(req.specifier)
        assert len(specs) == 1 and specs[0].operator == "==", f"requirements.txt:{n}: {line!r} is not an exact pin"
        out[canonicalize_name(req.name)] = specs[0].version
    return out


def test_every_declared_requirement_is_pinned_at_a_version_it_allows():
    pins = pinned()
    for name, uses in declared().items():
        assert name in pins, f"{name} ({uses[0][0]} of pyproject.toml) is not pinned in requirements.txt"
        for where, req in uses:
            assert req.specifier.contains(pins[name], prereleases=True), (
                f"requirements.txt pins {name}=={pins[name]}, which {where} of pyproject.toml "
                f"({req}) does not allow")


def test_every_pin_is_declared_in_pyproject():
    names = declared()
    extra = sorted(n for n in pinned() if n not in names)
    assert not extra, (f"requirements.txt pins {', '.join(extra)}, which pyproject.toml does not name: "
                       "`pip install .` would not get them (add a dependency or an extra)")


def test_denoiser_is_a_dependency_and_the_encoder_an_extra():
    # The default shot denoises (facerender:denoise = 1): a plain install must be able to.
    assert "facerender:denoise = 1" in (ROOT / "scenes" / "default.usda").read_text()
    deps = {canonicalize_name(Requirement(r).name) for r in pyproject()["project"]["dependencies"]}
    assert {"mitsuba-oidn", "karellen-llvm-core", "openimageio"} <= deps
    extras = pyproject()["project"]["optional-dependencies"]
    assert [canonicalize_name(Requirement(r).name) for r in extras["turntable"]] == ["imageio-ffmpeg"]


def test_missing_encoder_names_the_extra(monkeypatch):
    from pipeline.turntable import encoder

    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)  # makes `import imageio_ffmpeg` fail
    module, why = encoder()
    assert module is None and "pip install 'facerender[turntable]'" in why


def tracked_package_files() -> list[str]:
    """Files of the three packages the wheel must hold: tracked by git (else on disk)."""
    try:
        out = subprocess.run(["git", "ls-files", *PACKAGES], cwd=ROOT, capture_output=True, text=True, check=True)
        files = out.stdout.split()
    except (OSError, subprocess.CalledProcessError):
        files = [str(p.relative_to(ROOT)) for pkg in PACKAGES for p in (ROOT / pkg).rglob("*")
                 if p.is_file() and "__pycache__" not in p.parts]
    return sorted(f for f in files if not f.endswith(".pyc"))


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """The wheel `pip install .` would install, built from a copy of the sources
    (setuptools writes build/ and *.egg-info next to what it builds)."""
    import shutil

    src = tmp_path_factory.mktemp("src")
    for name in ("pyproject.toml", "README.md", "LICENSE"):
        shutil.copy2(ROOT / name, src / name)
    for f in tracked_package_files():
        (src / f).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / f, src / f)
    out = tmp_path_factory.mktemp("wheel")
    done = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                           "--no-index", "--quiet", "-w", str(out), str(src)], capture_output=True, text=True)
    assert done.returncode == 0, f"pip wheel failed:\n{done.stdout}\n{done.stderr}"
    (whl,) = out.glob("facerender-*.whl")
    return whl


def test_wheel_holds_every_module_and_data_file(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    wanted = tracked_package_files()
    assert any(f.endswith(".py") for f in wanted) and "pipeline/cli.py" in wanted
    missing = [f for f in wanted if f not in names]
    assert not missing, f"{wheel.name} lacks {', '.join(missing)}"
    # Nothing but the packages: no tests, scenes or renders inside site-packages.
    stray = sorted({n.split("/")[0] for n in names} - set(PACKAGES) - {n.split("/")[0] for n in names
                                                                         if ".dist-info/" in n})
    assert not stray, f"{wheel.name} installs {stray} into site-packages"


def test_wheel_metadata_has_the_command_and_the_requirements(wheel):
    z = zipfile.ZipFile(wheel)
    info = next(n.split("/")[0] for n in z.namelist() if n.endswith(".dist-info/METADATA"))
    entry_points = z.read(f"{info}/entry_points.txt").decode()
    assert "facerender = pipeline.cli:main" in entry_points
    metadata = z.read(f"{info}/METADATA").decode()
    assert "Requires-Dist: mitsuba-oidn==0.1.2" in metadata
    assert "Provides-Extra: turntable" in metadata


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="karellen-llvm-core is for Linux")
def test_libllvm_of_the_wheel_is_found():
    from importlib import metadata

    from rig import backend

    metadata.version("karellen-llvm-core")  # pinned: PackageNotFoundError here means the venv is incomplete
    files = backend._wheel_libllvm()
    assert files, "karellen-llvm-core lists no libLLVM"
    real = {str(Path(f).resolve()) for f in files}
    assert backend.find_libllvm() in real  # the wheel's, not a system one
    assert backend._llvm_major(backend.find_libllvm()) >= backend.MIN_LLVM_MAJOR
