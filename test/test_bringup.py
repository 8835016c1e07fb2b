"""Bring-up: the venv's setup.bash, the nodes' parameter files, the launch files.

* ``source .venv/setup.bash`` gives a shell what sourcing a ROS install does (the ament index
  finds gravsnake in the venv, LD_LIBRARY_PATH holds the directories the wheels' re-exec hook
  adds), and sourcing it again adds nothing.
* ``config/params/<node>.yaml``: a node started with ``--params-file`` has the file's values,
  and each file holds every parameter its node declares, at the default (so they cannot drift),
  but for LEFT_OUT.
* ``launch/gravsnake.launch.{xml,py}``, without ``launch`` (not in the wheels): the XML parses,
  the Python file is read with ``ast``, both start the same nodes with the same arguments, and
  every executable, parameter file and parameter they name exists or is declared.
"""

from __future__ import annotations

import ast
import os
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
import yaml
from rclpy.parameter import parameter_value_to_python

from rostools import LIB, Client, NodeProcess

ROOT = Path(__file__).resolve().parent.parent
NODES = ("sim", "controller", "sequencer")
PARAMS = ROOT / "config" / "params"
LAUNCH = ROOT / "launch"
# Not in the files: use_sim_time is the launch files' mode; rclpy declares the other itself.
LEFT_OUT = {"use_sim_time", "start_type_description_service"}
# One value a node's copy of its file changes, to show the file is what the node reads.
CHANGED = {"sim": ("seed", 7), "controller": ("k", 10.0), "sequencer": ("settle_time", 0.5)}
LAUNCH_ARGS = {"dynamics": "full", "mode": "realtime", "robot_description": "prototype"}


# ------------------------------------------------------------------------ setup.bash
@pytest.fixture(params=["repo-venv", "generated"])
def env_scripts(request, tmp_path) -> tuple[Path, Path]:
    """(prefix, folder of its setup.*): the repository's .venv, and scripts generated now by
    tools/install_ros_layout.py for the venv running the tests (so a checkout without a .venv
    of its own still tests the generator)."""
    if request.param == "repo-venv":
        venv = ROOT / ".venv"
        if not venv.is_dir() and Path(sys.prefix) != venv:
            pytest.skip(f"{venv} is not set up (make setup) and the tests run from another venv")
        return venv, venv
    sys.path.insert(0, str(ROOT / "tools"))
    try:
        import install_ros_layout
    finally:
        sys.path.remove(str(ROOT / "tools"))
    install_ros_layout.write_env_scripts(Path(sys.prefix), tmp_path)
    return Path(sys.prefix), tmp_path


def _clean_env(**extra) -> dict:
    """A login shell's environment: no ROS, no venv, no re-exec guard."""
    env = {k: v for k, v in os.environ.items() if k not in (
        "AMENT_PREFIX_PATH", "CMAKE_PREFIX_PATH", "LD_LIBRARY_PATH", "PYTHONPATH", "VIRTUAL_ENV",
        "_ROS_WHEELS_BOOTSTRAP_COMPLETE")}
    env["PATH"] = "/usr/local/bin:/usr/bin:/bin"
    env.update(extra)
    return env


def _sourced(shell: list[str], script: Path, times: int, env: dict) -> dict[str, str]:
    """The variables setup.* sets, after sourcing it ``times`` times."""
    names = ("PATH", "LD_LIBRARY_PATH", "AMENT_PREFIX_PATH", "CMAKE_PREFIX_PATH", "ROS_DISTRO")
    cmd = f". '{script}'; " * times + "; ".join(f'echo "{n}=${n}"' for n in names)
    out = subprocess.run([*shell, cmd], env=env, capture_output=True, text=True, timeout=30)
    assert out.returncode == 0, out.stderr
    return dict(line.split("=", 1) for line in out.stdout.splitlines())


def test_setup_bash_finds_the_package_share(env_scripts):
    prefix, folder = env_scripts
    code = ('from ament_index_python.packages import get_package_share_directory; '
            'print(get_package_share_directory("gravsnake"))')
    out = subprocess.run(["bash", "-c", f"source '{folder}/setup.bash' && python -c '{code}'"],
                         env=_clean_env(), capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == str(prefix / "share" / "gravsnake")


def test_setup_bash_sets_the_hooks_library_path(env_scripts):
    """LD_LIBRARY_PATH has the directories the wheels' re-exec hook computes, and PATH starts
    with the venv's bin, before any Python runs; what was there before stays, after them."""
    prefix, folder = env_scripts
    hook = subprocess.run([str(prefix / "bin" / "python"), "-c",
                           "import os; print(os.environ['LD_LIBRARY_PATH'])"],
                          env=_clean_env(), capture_output=True, text=True, timeout=60)
    assert hook.returncode == 0, hook.stderr
    got = _sourced(["bash", "-c"], folder / "setup.bash", 1, _clean_env(LD_LIBRARY_PATH="/opt/x"))
    ld = got["LD_LIBRARY_PATH"].split(":")
    assert set(ld[:-1]) == set(hook.stdout.strip().split(":")) and ld[-1] == "/opt/x"
    assert got["PATH"].split(":")[0] == str(prefix / "bin")
    assert got["AMENT_PREFIX_PATH"] == got["CMAKE_PREFIX_PATH"] == str(prefix)
    assert got["ROS_DISTRO"] == "jazzy"


@pytest.mark.parametrize("shell", ["bash", "sh", "zsh"])
def test_sourcing_twice_adds_nothing(env_scripts, shell):
    prefix, folder = env_scripts
    if shutil.which(shell) is None:
        pytest.skip(f"no {shell} here")
    script = folder / ("setup.sh" if shell == "sh" else f"setup.{shell}")
    env = _clean_env(AMENT_PREFIX_PATH="/opt/ros/jazzy")
    once = _sourced([shell, "-c"], script, 1, env)
    assert once == _sourced([shell, "-c"], script, 2, env)
    for name in ("PATH", "LD_LIBRARY_PATH", "AMENT_PREFIX_PATH"):
        parts = once[name].split(":")
        assert len(parts) == len(set(parts)), f"{name} has duplicates: {once[name]}"
    assert once["AMENT_PREFIX_PATH"] == f"{prefix}:/opt/ros/jazzy"

