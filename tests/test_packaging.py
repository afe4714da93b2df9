"""What a user installs: the wheel holds every module of the package and nothing else at the
top of site-packages, each module imports from the wheel alone, and the requirements resolve
for the platforms users have (macOS arm64, Windows and Linux x86-64) after their markers."""
import configparser
import json
import shutil
import subprocess
import sys
import zipfile
from concurrent.futures import ThreadPoolExecutor

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

from tests.conftest import ROOT

PACKAGE = "keras_dqn"
# what a build of the checkout does not read: its history, run outputs, build outputs, venvs
NOT_SOURCE = (".git", "checkpoints", "build", "dist", "*.egg-info", "__pycache__",
              ".pytest_cache", ".sb3-venv", ".gpu-venv", "out", "*.h5", "*.npz", "*.mp4")

# in a fresh `python -S`: the wheel's folder first, this interpreter's site-packages after it
# (their .pth files unread, so an editable install of the checkout cannot answer), what only an
# extra or the tests install hidden (an install without extras has none of it), then every
# module of the package imported and the installed command's entry point run: its settings of
# the car report, and a short CartPole run
IMPORT_ALL = r"""
import importlib, importlib.abc, importlib.metadata, io, json, contextlib, sys
wheel, names, site, run_dir = (sys.argv[1], json.loads(sys.argv[2]), json.loads(sys.argv[3]),
                               sys.argv[4])
EXTRAS_ONLY = {"ray", "imageio_ffmpeg", "pytest", "xdist", "_pytest"}

class NotInstalled(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in EXTRAS_ONLY:
            raise ModuleNotFoundError(f"No module named {name!r} (an extra's)")

sys.meta_path.insert(0, NotInstalled())
sys.path[:0] = [wheel]
sys.path += site
outside = {}
for name in names:
    module = importlib.import_module(name)
    if not module.__file__.startswith(wheel):
        outside[name] = module.__file__
points = [ep for ep in importlib.metadata.entry_points(group="console_scripts", name="keras-dqn")
          if str(ep.dist.locate_file("")).startswith(wheel)]
codes, out = [], io.StringIO()
for argv in (["--config", "car_racing", "--show"],
             ["--config", "cartpole", "--steps", "200", "--seed", "0", "--run-dir", run_dir,
              "--set", "tensorboard=0", "learn_start=100"]):
    sys.argv = ["keras-dqn", *argv]
    with contextlib.redirect_stdout(out):
        codes.append(points[0].load()() if points else None)
print(json.dumps({"outside": outside, "points": len(points), "codes": codes,
                  "shown": out.getvalue()[:200], "trained": out.getvalue()[-300:]}))
"""


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    """The wheel built from a copy of the checkout (so no build/ or egg-info lands in it)."""
    work = tmp_path_factory.mktemp("wheel")
    source = work / "source"
    shutil.copytree(ROOT, source, ignore=shutil.ignore_patterns(*NOT_SOURCE))
    built = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
         "-w", str(work / "dist"), str(source)], capture_output=True, text=True, timeout=300)
    assert built.returncode == 0, built.stderr[-3000:]
    [path] = (work / "dist").glob("*.whl")
    return path


def source_modules():
    return sorted(str(p.relative_to(ROOT)) for p in (ROOT / PACKAGE).rglob("*.py"))


def test_the_wheel_holds_every_module_and_only_the_package_at_the_top(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    assert sorted(n for n in names if n.endswith(".py")) == source_modules()
    top = {n.split("/")[0] for n in names}
    assert top == {PACKAGE, next(t for t in top if t.endswith(".dist-info"))}, top
    points = zipfile.ZipFile(wheel).read(
        next(n for n in names if n.endswith("entry_points.txt"))).decode()
    assert "keras-dqn = keras_dqn.main:console" in points


def test_every_module_imports_from_the_wheel_alone(wheel, tmp_path):
    unpacked = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(unpacked)
    modules = [p.removesuffix(".py").removesuffix("/__init__").replace("/", ".")
               for p in source_modules()]
    site = [p for p in sys.path if p.endswith("site-packages")]
    result = subprocess.run(
        [sys.executable, "-S", "-c", IMPORT_ALL, str(unpacked), json.dumps(modules),
         json.dumps(site), str(tmp_path / "run")], capture_output=True, text=True,
        cwd=tmp_path, timeout=300)
    assert result.returncode == 0, result.stderr[-3000:]
    found = json.loads(result.stdout.strip().splitlines()[-1])
    assert found["outside"] == {}, f"imported from outside the wheel: {found['outside']}"
    assert found["points"] == 1 and found["codes"] == [0, 0], found
    assert found["shown"].startswith("--config car_racing (car_racing report)"), found
    assert "checkpoint: " in found["trained"] and (tmp_path / "run" / "checkpoint.h5").exists()


# The platforms' marker variables (PEP 508) and pip's tags for them. pip matches a Linux tag
# exactly, so each manylinux level a wheel may carry is named; a macOS tag covers older ones.
PLATFORMS = {
    "macOS arm64": ({"sys_platform": "darwin", "platform_system": "Darwin",
                     "platform_machine": "arm64", "os_name": "posix"}, ["macosx_14_0_arm64"]),
    "macOS x86-64": ({"sys_platform": "darwin", "platform_system": "Darwin",
                      "platform_machine": "x86_64", "os_name": "posix"}, ["macosx_13_0_x86_64"]),
    "Windows x86-64": ({"sys_platform": "win32", "platform_system": "Windows",
                        "platform_machine": "AMD64", "os_name": "nt"}, ["win_amd64"]),
    "Linux x86-64": ({"sys_platform": "linux", "platform_system": "Linux",
                      "platform_machine": "x86_64", "os_name": "posix"},
                     ["manylinux2014_x86_64"]
                     + [f"manylinux_2_{n}_x86_64" for n in range(17, 40)]),
    "Linux aarch64": ({"sys_platform": "linux", "platform_system": "Linux",
                       "platform_machine": "aarch64", "os_name": "posix"},
                      ["manylinux2014_aarch64"]
                      + [f"manylinux_2_{n}_aarch64" for n in range(17, 40)]),
}
PYTHON = "3.11"
EXTRAS = ("test", "video", "sweep", "gpu")


def requirements(environment):
    """setup.cfg's requirements and those of every extra that apply on `environment`."""
    cfg = configparser.ConfigParser()
    cfg.read(ROOT / "setup.cfg")
    lines = cfg["options"]["install_requires"].splitlines()
    for extra in EXTRAS:
        lines += cfg["options.extras_require"][extra].splitlines()
    found = [Requirement(line) for line in lines if line.strip()]
    return [r for r in found if r.marker is None or r.marker.evaluate(environment)]


def marker_environment(variables):
    return {"python_version": PYTHON, "python_full_version": f"{PYTHON}.0",
            "implementation_name": "cpython", "platform_python_implementation": "CPython",
            "platform_release": "", "platform_version": "", "extra": "", **variables}


def named_by_extras(requirement, environment):
    """The requirements an installed dependency's named extras add (`gymnasium[box2d]` adds
    box2d and pygame): what a user's install resolves besides the direct ones."""
    import importlib.metadata
    try:
        declared = importlib.metadata.requires(requirement.name) or []
    except importlib.metadata.PackageNotFoundError:
        return []
    added = []
    for line in declared:
        dependency = Requirement(line)
        if dependency.marker and any(dependency.marker.evaluate({**environment, "extra": e})
                                     for e in requirement.extras) \
                and not dependency.marker.evaluate({**environment, "extra": ""}):
            dependency.marker = None
            added.append(dependency)
    return added


def index_versions(name, tags):
    """Versions pip sees for `name` as binary wheels for these tags, without downloading."""
    command = [sys.executable, "-m", "pip", "index", "versions", name, "--python-version",
               PYTHON, "--only-binary=:all:", "--disable-pip-version-check", "--retries", "1",
               "--timeout", "15"]
    for tag in tags:
        command += ["--platform", tag]
    try:
        result = subprocess.run(command, capture_output=True, text=True, timeout=120)
    except subprocess.TimeoutExpired:
        return []
    for line in result.stdout.splitlines():
        if line.startswith("Available versions:"):
            return [Version(v) for v in line.split(":", 1)[1].split(",")]
    return []


@pytest.fixture(scope="module")
def registry():
    if not index_versions("pip", ["any"]) and not index_versions("numpy", PLATFORMS[
            "Linux x86-64"][1]):
        pytest.skip("no package registry can be reached (pip index versions pip found none): "
                    "the platforms' dependencies are not checked")


# Linux on ARM is left out: gymnasium[box2d] pins box2d 2.3.10, which has no aarch64 wheel (the
# install builds it from source there, with swig); its TensorFlow is checked by the markers test
RESOLVED = [p for p in PLATFORMS if p != "Linux aarch64"]


@pytest.mark.parametrize("platform", RESOLVED)
def test_the_requirements_resolve_for_each_platform(platform, registry):
    variables, tags = PLATFORMS[platform]
    environment = marker_environment(variables)
    wanted = requirements(environment)
    wanted += [added for r in list(wanted) for added in named_by_extras(r, environment)]
    wanted = list({(canonicalize_name(r.name), str(r.specifier)): r for r in wanted}.values())
    with ThreadPoolExecutor(8) as pool:
        available = list(pool.map(lambda r: index_versions(r.name, tags), wanted))
    missing = [f"{r} (binary wheels for {platform}: {', '.join(map(str, found[:5])) or 'none'})"
               for r, found in zip(wanted, available)
               if not any(r.specifier.contains(v) for v in found)]
    assert not missing, f"{platform}, Python {PYTHON}: no wheel satisfies " + "; ".join(missing)


def test_the_markers_pick_the_tensorflow_build_of_each_platform():
    """macOS (both chips) and Linux on ARM get `tensorflow` (no tensorflow-cpu wheel there),
    Linux and Windows on x86-64 `tensorflow-cpu`, and the gpu extra `tensorflow[and-cuda]` on
    Linux only."""
    cases = {p: marker_environment(v) for p, (v, _) in PLATFORMS.items()}
    for platform, environment in cases.items():
        builds = {f"{r.name}{'[' + ','.join(sorted(r.extras)) + ']' if r.extras else ''}"
                  for r in requirements(environment) if r.name.startswith("tensorflow")}
        expected = {"macOS arm64": {"tensorflow"}, "macOS x86-64": {"tensorflow"},
                    "Windows x86-64": {"tensorflow-cpu"},
                    "Linux x86-64": {"tensorflow-cpu", "tensorflow[and-cuda]"},
                    "Linux aarch64": {"tensorflow", "tensorflow[and-cuda]"}}[platform]
        assert builds == expected, platform


STAND_IN = {"tensorflow-cpu": "cpu", "tensorflow": "gpu"}  # both write tensorflow/


def stand_in_wheel(folder, name, build):
    """A tiny wheel named as a TensorFlow build, whose tensorflow/__init__.py says which."""
    dist, version = name.replace("-", "_"), "99.0"
    info = f"{dist}-{version}.dist-info"
    files = {"tensorflow/__init__.py": f"BUILD = {build!r}\n",
             f"{info}/METADATA": f"Metadata-Version: 2.1\nName: {name}\nVersion: {version}\n"
                                 "Provides-Extra: and-cuda\n",
             f"{info}/WHEEL": "Wheel-Version: 1.0\nGenerator: test\nRoot-Is-Purelib: true\n"
                              "Tag: py3-none-any\n"}
    with zipfile.ZipFile(folder / f"{dist}-{version}-py3-none-any.whl", "w") as wheel:
        for path, text in files.items():
            wheel.writestr(path, text)
        wheel.writestr(f"{info}/RECORD", "".join(f"{p},,\n" for p in [*files, f"{info}/RECORD"]))


def test_the_gpu_extra_leaves_the_gpu_build_in_place(tmp_path):
    """`.[gpu]` on Linux installs `tensorflow[and-cuda]` beside the base's `tensorflow-cpu`;
    both write the folder tensorflow/, so the GPU build is in use only if pip installs it
    last. Checked with stand-in wheels of the same names and setup.cfg's own TensorFlow lines,
    installed by this pip (which orders ties by name, tensorflow-cpu first)."""
    pytest.importorskip("setuptools")
    wheels, project = tmp_path / "wheels", tmp_path / "project"
    wheels.mkdir()
    for name, build in STAND_IN.items():
        stand_in_wheel(wheels, name, build)
    linux = marker_environment(PLATFORMS["Linux x86-64"][0])
    lines = [r for r in requirements(linux) if r.name in STAND_IN]
    base = [str(r) for r in lines if r.name == "tensorflow-cpu"]
    gpu = [str(r) for r in lines if r.name == "tensorflow"]
    assert base and gpu, lines
    (project / "stand_in").mkdir(parents=True)
    (project / "stand_in" / "__init__.py").write_text("")
    (project / "setup.py").write_text(
        "from setuptools import setup\n"
        f"setup(name='stand-in', version='1', packages=['stand_in'], install_requires={base!r},"
        f" extras_require={{'gpu': {gpu!r}}})\n")
    target = tmp_path / "site"
    installed = subprocess.run(
        [sys.executable, "-m", "pip", "install", "--no-index", "--find-links", str(wheels),
         "--no-build-isolation", "--disable-pip-version-check", "--target", str(target),
         "--isolated", f"{project}[gpu]"], capture_output=True, text=True, timeout=300)
    assert installed.returncode == 0, installed.stdout[-2000:] + installed.stderr[-2000:]
    assert (target / "tensorflow" / "__init__.py").read_text() == "BUILD = 'gpu'\n", \
        installed.stdout[-2000:]
