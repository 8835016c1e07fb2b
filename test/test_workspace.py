"""The workspace: what `make test` set up, what package.xml declares, and the colcon path.

* The venv has the layout of a ROS install: ``lib/gravsnake/<exe>``, the ament index entry,
  ``share/gravsnake/package.xml``.
* package.xml (format 3, parsed with catkin_pkg) declares every package the code imports
  (found with ``ast``, not by hand), and gravsnake_interfaces declares what its messages use.
* ``tools/setup.sh`` on an unchanged tree does no step.
* A Jazzy user's ``colcon build --base-paths <repo> <repo>/gravsnake_interfaces`` builds both
  packages into a scratch workspace, and the controller it installs starts from
  ``install/setup.bash`` and serves its parameters. The build starts with the session, in the
  background at idle priority (conftest.py), and the colcon tests wait for it.
* In that build, gravsnake_interfaces' build tree is the one ``tools/setup.sh`` compiled from
  the same CMake project (linked into the scratch build base): colcon configures, builds and
  installs the package as it does any ament_cmake tree, and the generated C++ that setup
  compiled already is not compiled again (that is about 110 CPU-seconds, a tenth of the
  suite's). The tree is put back as setup left it: its install prefix and install manifest.
  ``GRAVSNAKE_COLCON_FROM_SCRATCH=1`` (``make colcon-check`` sets it) compiles everything anew.
"""

from __future__ import annotations

import ast
import atexit
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
VENV = Path(sys.prefix)
EXECUTABLES = ("sim", "controller", "sequencer", "hardware", "urdf", "gravsnake")   # gravsnake: the CLI

# Python import name -> the package.xml key that provides it (a ROS package or a rosdep key).
IMPORT_KEYS = {
    "rclpy": "rclpy",
    "can": "python3-can",
    "canopen": "python3-canopen",
    "rcl_interfaces": "rcl_interfaces",
    "action_msgs": "action_msgs",
    "unique_identifier_msgs": "unique_identifier_msgs",
    "builtin_interfaces": "builtin_interfaces",
    "std_msgs": "std_msgs",
    "sensor_msgs": "sensor_msgs",
    "diagnostic_msgs": "diagnostic_msgs",
    "visualization_msgs": "visualization_msgs",
    "rosgraph_msgs": "rosgraph_msgs",
    "geometry_msgs": "geometry_msgs",
    "ament_index_python": "ament_index_python",
    "gravsnake_interfaces": "gravsnake_interfaces",
    "numpy": "python3-numpy",
    "scipy": "python3-scipy",
    "yaml": "python3-yaml",
    "mujoco": "python3-mujoco-pip",
    "matplotlib": "python3-matplotlib",
    "mcap": "python3-mcap-pip",
    "mcap_ros2": "python3-mcap-ros2-support-pip",
    "dask": "python3-dask",
    "distributed": "python3-distributed",
    "pyarrow": "python3-pyarrow-pip",
    # tests only
    "pytest": "python3-pytest",
    "hypothesis": "python3-hypothesis",
    "domain_coordinator": "domain_coordinator",
    "urdf_parser_py": "urdfdom_py",
    "catkin_pkg": "python3-catkin-pkg",
}
OWN = {"gravsnake_control", "gravsnake_sim"}


def imported_modules(paths) -> dict[str, set[str]]:
    """Top-level modules imported by the Python files in ``paths`` -> the files importing them."""
    found: dict[str, set[str]] = {}
    for path in paths:
        tree = ast.parse(path.read_text(), filename=str(path))
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            for name in names:
                found.setdefault(name.split(".")[0], set()).add(str(path.relative_to(ROOT)))
    return found


def third_party(found: dict[str, set[str]], local: set[str]) -> dict[str, set[str]]:
    return {m: f for m, f in found.items() if m not in sys.stdlib_module_names and m not in local}


@pytest.fixture(scope="module")
def manifest():
    from catkin_pkg.package import parse_package

    return parse_package(str(ROOT / "package.xml"))


# ------------------------------------------------------------------- the venv layout
@pytest.mark.parametrize("exe", EXECUTABLES)
def test_venv_executable_where_ros2_run_looks(exe):
    path = VENV / "lib" / "gravsnake" / exe
    assert path.is_file(), f"{path} missing: run tools/setup.sh"
    assert os.access(path, os.X_OK), f"{path} is not executable"
    assert path.read_text().startswith(f"#!{VENV}/bin/python"), "must run the venv's interpreter"


def test_venv_executables_match_console_scripts():
    from importlib.metadata import distribution

    scripts = {ep.name for ep in distribution("gravsnake").entry_points if ep.group == "console_scripts"}
    assert scripts == set(EXECUTABLES)
    assert {p.name for p in (VENV / "lib" / "gravsnake").iterdir()} == scripts


def test_venv_ament_index(monkeypatch):
    from ament_index_python.packages import get_package_prefix, get_package_share_directory

    index = VENV / "share" / "ament_index" / "resource_index" / "packages"
    assert (index / "gravsnake").is_file()
    assert (index / "gravsnake_interfaces").is_file()
    assert (VENV / "share" / "gravsnake" / "package.xml").read_text() == (ROOT / "package.xml").read_text()
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(VENV))
    assert Path(get_package_prefix("gravsnake")) == VENV
    share = Path(get_package_share_directory("gravsnake"))
    assert (share / "config" / "prototype.yaml").is_file()


# ----------------------------------------------------------------------- package.xml
def test_package_xml_is_format_3_and_valid(manifest):
    manifest.validate()
    assert manifest.package_format == 3
    assert manifest.name == "gravsnake"
    assert manifest.get_build_type() == "ament_python"
    assert (ROOT / "resource" / "gravsnake").is_file(), "the ament index marker colcon installs"


def test_package_xml_declares_every_runtime_import(manifest):
    """Every ROS package or Python library the nodes import is a <depend> or <exec_depend>."""
    files = sorted(p for d in OWN for p in (ROOT / d).rglob("*.py"))
    found = third_party(imported_modules(files), OWN)
    unknown = sorted(set(found) - set(IMPORT_KEYS))
    assert not unknown, (f"imports with no known package.xml key: {unknown} (in "
                         f"{sorted(set().union(*(found[m] for m in unknown)))}); add them to IMPORT_KEYS "
                         "here and to package.xml")
    run = {d.name for d in manifest.build_depends + manifest.exec_depends}
    run |= {d.name for d in manifest.build_export_depends}
    missing = {IMPORT_KEYS[m]: sorted(found[m]) for m in found if IMPORT_KEYS[m] not in run}
    assert not missing, f"package.xml lacks <depend>/<exec_depend> for {missing}"


def test_package_xml_declares_every_test_import(manifest):
    files = sorted((ROOT / "test").glob("*.py"))
    # the tests' own helpers, and the repository's scripts they load from tools/ and bench/
    local = OWN | {p.stem for d in ("test", "tools", "bench") for p in (ROOT / d).glob("*.py")}
    found = third_party(imported_modules(files), local)
    unknown = sorted(set(found) - set(IMPORT_KEYS))
    assert not unknown, f"test imports with no known package.xml key: {unknown}"
    declared = {d.name for d in manifest.build_depends + manifest.exec_depends + manifest.test_depends}
    missing = {IMPORT_KEYS[m]: sorted(found[m]) for m in found if IMPORT_KEYS[m] not in declared}
    assert not missing, f"package.xml lacks <test_depend> for {missing}"


def test_interfaces_package_xml_declares_what_the_messages_use():
    from catkin_pkg.package import parse_package

    pkg = parse_package(str(ROOT / "gravsnake_interfaces" / "package.xml"))
    pkg.validate()
    assert pkg.package_format == 3
    assert pkg.get_build_type() == "ament_cmake"
    assert "rosidl_interface_packages" in [g.name for g in pkg.member_of_groups]
    assert {"ament_cmake", "rosidl_default_generators"} <= {d.name for d in pkg.buildtool_depends}
    assert "rosidl_default_runtime" in {d.name for d in pkg.exec_depends}
    used = set()
    files = sorted((ROOT / "gravsnake_interfaces").glob("*/*.*"))
    for f in files:
        for line in f.read_text().splitlines():
            m = re.match(r"\s*([a-z][a-z0-9_]*)/[A-Z]\w*", line)
            if m:
                used.add(m.group(1))
    cmake = (ROOT / "gravsnake_interfaces" / "CMakeLists.txt").read_text()
    declared = {d.name for d in pkg.build_depends} & {d.name for d in pkg.exec_depends}
    for dep in used:
        assert dep in declared, f"gravsnake_interfaces uses {dep} but package.xml does not <depend> on it"
        assert f"find_package({dep} REQUIRED)" in cmake
    for f in files:   # every interface file is generated
        assert f'"{f.parent.name}/{f.name}"' in cmake, f"{f.name} is not in rosidl_generate_interfaces"


def test_interfaces_doc_describes_every_field():
    """docs/interfaces.md names every field and constant of every message and action."""
    doc = (ROOT / "docs" / "interfaces.md").read_text()
    missing = []
    for f in sorted((ROOT / "gravsnake_interfaces").glob("*/*.*")):
        if f.suffix not in (".msg", ".action", ".srv"):
            continue
        assert f"gravsnake_interfaces/{f.parent.name}/{f.stem}" in doc or f"`{f.stem}`" in doc, f.name
        for line in f.read_text().splitlines():
            line = line.split("#", 1)[0].strip()
            if not line or line == "---":
                continue
            name = line.split()[1].split("=")[0]
            if f"`{name}`" not in doc:
                missing.append(f"{f.stem}.{name}")
    assert not missing, f"docs/interfaces.md does not describe {missing}"


# --------------------------------------------------------------------------- set-up
def test_setup_is_idempotent():
    """On an unchanged tree (make test just ran it) the set-up does no step and says so."""
    t0 = time.monotonic()
    out = subprocess.run(["bash", str(ROOT / "tools" / "setup.sh")], capture_output=True, text=True,
                         timeout=600)
    took = time.monotonic() - t0
    assert out.returncode == 0, out.stdout + out.stderr
    lines = [ln for ln in out.stdout.splitlines() if ln.startswith("[setup]")]
    assert "[setup] up to date, skipped: venv wheels interfaces package" in lines, (
        f"the set-up did work on an unchanged tree ({took:.1f} s):\n{out.stdout}{out.stderr}")
    did = [ln for ln in lines if not ln.startswith(("[setup] up to date", "[setup] ready"))]
    assert not did, did


# --------------------------------------------------------------------------- colcon
def _ros_env(**extra) -> dict:
    """The environment a Jazzy user has after sourcing /opt/ros/jazzy, with the venv as the
    underlay: its python and colcon first on PATH, its prefix for CMake and ament, and the
    LD_LIBRARY_PATH the wheels' re-exec hook computed (inherited by this process)."""
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    env.update(
        PATH=f"{VENV / 'bin'}{os.pathsep}{env.get('PATH', '')}",
        CMAKE_PREFIX_PATH=str(VENV),
        AMENT_PREFIX_PATH=str(VENV),
        LD_LIBRARY_PATH=os.environ.get("LD_LIBRARY_PATH", ""),
        PYTHONWARNINGS="ignore::DeprecationWarning",
    )
    env.update(extra)
    return env


def _ignored() -> set:
    """Untracked and ignored paths of the checkout (caches aside); empty outside a git checkout."""
    out = subprocess.run(["git", "-C", str(ROOT), "ls-files", "--others", "--exclude-standard",
                          "--ignored", "--directory"], capture_output=True, text=True)
    if out.returncode != 0:   # not a git checkout (a tarball): nothing to compare
        return set()
    return {p for p in out.stdout.split() if not re.search(r"(__pycache__|\.pytest_cache|\.hypothesis)", p)}


def _idle_child() -> None:
    """preexec_fn of the build: the idle scheduling class, so that it takes only CPU time no other
    process wants (the tests beside it keep their timing), and an end with the test run."""
    from gravsnake_control.core.admission import parent_death_signal
    if hasattr(os, "SCHED_IDLE"):       # Linux
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    parent_death_signal()


class ColconBuild:
    """The documented colcon build of both packages into a scratch workspace, run in the
    background from the start of the test session (:func:`start_colcon_build`)."""

    def __init__(self):
        self.ws = Path(tempfile.mkdtemp(prefix="gravsnake-colcon-"))
        self.before = _ignored()
        self.reused = None if os.environ.get("GRAVSNAKE_COLCON_FROM_SCRATCH") else _SetupTree.lend(self.ws)
        self.cmd = ["colcon", "--log-base", str(self.ws / "log"), "build",
                    "--base-paths", str(ROOT), str(ROOT / "gravsnake_interfaces"),
                    "--build-base", str(self.ws / "build"), "--install-base", str(self.ws / "install"),
                    "--cmake-args", "-DBUILD_TESTING=OFF"]
        # MAKEFLAGS: colcon's default "-jN -lN" stops make from running jobs in parallel while the
        # machine's load is above N, which makes a busy test run much slower.
        env = _ros_env(COLCON_HOME=str(self.ws / ".colcon"), MAKEFLAGS=f"-j{os.cpu_count() or 2}")
        self.out = open(self.ws / "colcon.out", "w+")
        self.t0 = time.monotonic()
        self.proc = subprocess.Popen(self.cmd, cwd=self.ws, env=env, stdout=self.out, stderr=subprocess.STDOUT,
                                     preexec_fn=_idle_child)
        atexit.register(self.close)

    def wait(self, timeout: float) -> str:
        """Wait for the build; its output. Fails the test if it fails or leaves files in the source tree."""
        waited = time.monotonic()
        code = self.proc.wait(timeout)
        self.out.seek(0)
        output = self.out.read()
        print(f"colcon build of both packages: {time.monotonic() - self.t0:.1f} s since the session "
              f"started it in the background, {time.monotonic() - waited:.1f} s of them waited for here")
        self._give_back()
        assert code == 0, f"{shlex.join(self.cmd)} failed:\n{output[-6000:]}"
        assert "Summary: 2 packages finished" in output, output[-6000:]
        assert _ignored() == self.before, "colcon wrote into the source tree: " + str(_ignored() - self.before)
        return output

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)
        self._give_back()
        self.out.close()
        shutil.rmtree(self.ws, ignore_errors=True)


    def _give_back(self) -> None:
        if self.reused is not None:
            self.reused.give_back()
            self.reused = None


class _SetupTree:
    """The build tree of gravsnake_interfaces that tools/setup.sh compiled, lent to one colcon
    build: linked as ``<ws>/build/gravsnake_interfaces`` (CMake works in the tree's real path,
    the one its cache names) and held under a lock, so two sessions never configure it at once."""

    def __init__(self, tree: Path, lock):
        self.tree, self.lock = tree, lock
        self.manifest = tree / "install_manifest.txt"
        self.saved = self.manifest.read_bytes() if self.manifest.exists() else None

    @classmethod
    def lend(cls, ws: Path) -> "_SetupTree | None":
        """The tree linked into ``ws``; None when setup left no complete tree (a full build then)."""
        import fcntl
        tree = ROOT / "build" / "venv" / "gravsnake_interfaces"
        if not (tree / "CMakeCache.txt").is_file():
            return None
        lock = open(tree.parent / "gravsnake_interfaces.colcon-lock", "w")
        fcntl.flock(lock, fcntl.LOCK_EX)
        (ws / "build").mkdir()
        (ws / "build" / "gravsnake_interfaces").symlink_to(tree, target_is_directory=True)
        return cls(tree, lock)

    def give_back(self) -> None:
        """The tree as setup left it: its install prefix (the venv), its manifest, no colcon files."""
        try:
            out = subprocess.run(["cmake", f"-DCMAKE_INSTALL_PREFIX={VENV}", str(self.tree)], env=_ros_env(),
                                 capture_output=True, text=True, timeout=300)
            assert out.returncode == 0, f"re-configuring {self.tree} for the venv failed:\n{out.stdout[-3000:]}"
            if self.saved is None:
                self.manifest.unlink(missing_ok=True)
            else:
                self.manifest.write_bytes(self.saved)
            for name in ("cmake_args.last", "colcon_build.rc", "colcon_command_prefix_build.sh",
                         "colcon_command_prefix_build.sh.env"):
                (self.tree / name).unlink(missing_ok=True)
        finally:
            self.lock.close()


_build: ColconBuild | None = None


def start_colcon_build() -> ColconBuild:
    """The session's colcon build, started now if it is not running yet. conftest.py starts it
    once the tests are collected (under xdist: with the first test of the worker that runs the
    colcon tests), if any of them needs it: a build takes a minute or more of both cores, and in
    the background it uses the CPU the other tests leave idle."""
    global _build
    if _build is None:
        _build = ColconBuild()
    return _build


@pytest.fixture(scope="module")
def colcon_ws():
    """Both packages built with colcon, the documented way, in a scratch workspace."""
    build = start_colcon_build()
    build.wait(timeout=1700)
    return build.ws


# The build is about 10 s on setup's compiled tree (60-100 s from scratch on two idle cores). Under
# xdist both colcon tests run on the worker of the ROS tests, so that one build serves them.
@pytest.mark.slow
@pytest.mark.xdist_group("ros")
@pytest.mark.timeout(1800)
def test_colcon_builds_both_packages(colcon_ws):
    install = colcon_ws / "install"
    for exe in EXECUTABLES:
        path = install / "gravsnake" / "lib" / "gravsnake" / exe
        assert path.is_file() and os.access(path, os.X_OK), f"{path} missing or not executable"
    for pkg in ("gravsnake", "gravsnake_interfaces"):
        assert (install / pkg / "share" / "ament_index" / "resource_index" / "packages" / pkg).is_file()
        assert (install / pkg / "share" / pkg / "package.xml").is_file()
    assert (install / "gravsnake" / "share" / "gravsnake" / "config" / "prototype.yaml").is_file()
    assert (install / "gravsnake_interfaces" / "lib" / "python3.11" / "site-packages"
            / "gravsnake_interfaces" / "action" / "__init__.py").is_file()
    assert (install / "setup.bash").is_file()


@pytest.mark.slow
@pytest.mark.ros
@pytest.mark.timeout(1800)
def test_colcon_installed_controller_serves_parameters(colcon_ws):
    """``source install/setup.bash`` then the installed controller: its code and interfaces
    come from the colcon install, it answers the parameter services, stops cleanly on SIGINT."""
    from rostools import Client

    install = colcon_ws / "install"
    setup = shlex.quote(str(install / "setup.bash"))
    env = _ros_env()
    probe = subprocess.run(
        ["bash", "-c", f"source {setup} && python -c 'import gravsnake_control, gravsnake_interfaces, "
         f"sys; print(gravsnake_control.__file__); print(gravsnake_interfaces.__file__)'"],
        env=env, cwd=colcon_ws, capture_output=True, text=True, timeout=60)
    assert probe.returncode == 0, probe.stderr
    for line in probe.stdout.split():
        assert line.startswith(str(install)), f"imported {line}, not the colcon install"

    exe = shlex.quote(str(install / "gravsnake" / "lib" / "gravsnake" / "controller"))
    log = colcon_ws / "controller.log"
    with open(log, "wb") as f:
        proc = subprocess.Popen(
            ["bash", "-c", f"source {setup} && exec {exe} --ros-args -r __node:=colcon_controller "
             "-p k:=9.0"], env=env, cwd=colcon_ws, stdout=f, stderr=subprocess.STDOUT)
    client = Client("colcon_probe")
    try:
        try:
            values = client.get_parameters("colcon_controller", ["k", "tilt_limit"], timeout=60)
        except AssertionError as e:   # say what the controller said
            raise AssertionError(f"{e} (controller {'running' if proc.poll() is None else 'exited'}):\n"
                                 f"{log.read_text(errors='replace')[-3000:]}") from None
        assert values[0].double_value == 9.0
        assert values[1].double_value > 0.0
        res = client.set_parameters("colcon_controller", {"k": 10.0})
        assert res[0].successful, res[0].reason
        res = client.set_parameters("colcon_controller", {"k": 0.5})
        assert not res[0].successful and "k" in res[0].reason, res[0].reason
        assert client.get_parameters("colcon_controller", ["k"])[0].double_value == 10.0
    finally:
        client.close()
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
        try:
            code = proc.wait(15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
            code = None
    output = log.read_text(errors="replace")
    assert code == 0, f"controller exited {code}:\n{output[-3000:]}"
    assert "Traceback" not in output, output[-3000:]


def test_colcon_is_available():
    """The documented colcon path needs colcon-common-extensions in the venv."""
    assert shutil.which("colcon", path=str(VENV / "bin")), "colcon not in the venv (requirements.lock)"
