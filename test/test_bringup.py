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
LAUNCH_ARGS = {"dynamics": "full", "mode": "realtime", "robot_description": "prototype", "wing_box": ""}


# ------------------------------------------------------------------------ setup.bash
@pytest.fixture(params=["repo-venv", "generated"])
def env_scripts(request, tmp_path) -> tuple[Path, Path]:
    """(prefix, folder of its setup.*): the repository's .venv, and scripts generated now by
    tools/install_ros_layout.py for the venv running the tests (so a checkout without a .venv
    of its own still tests the generator)."""
    if request.param == "repo-venv":
        venv = ROOT / ".venv"
        assert venv.is_dir(), f"{venv} is not set up: run the tests with make test (it sets it up)"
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


def test_setup_zsh_sources_the_posix_script(env_scripts):
    """zsh is not on every machine: its script is the POSIX one, which the shells below run."""
    _, folder = env_scripts
    lines = [x for x in (folder / "setup.zsh").read_text().splitlines() if x and not x.startswith("#")]
    assert lines == [f". '{folder / 'setup.sh'}'"]


@pytest.mark.parametrize("shell", ["bash", "sh"])
def test_sourcing_twice_adds_nothing(env_scripts, shell):
    prefix, folder = env_scripts
    script = folder / ("setup.sh" if shell == "sh" else f"setup.{shell}")
    env = _clean_env(AMENT_PREFIX_PATH="/opt/ros/jazzy")
    once = _sourced([shell, "-c"], script, 1, env)
    assert once == _sourced([shell, "-c"], script, 2, env)
    for name in ("PATH", "LD_LIBRARY_PATH", "AMENT_PREFIX_PATH"):
        parts = once[name].split(":")
        assert len(parts) == len(set(parts)), f"{name} has duplicates: {once[name]}"
    assert once["AMENT_PREFIX_PATH"] == f"{prefix}:/opt/ros/jazzy"


# ------------------------------------------------------------------- parameter files
def _file_params(path: Path) -> dict:
    data = yaml.safe_load(path.read_text())
    assert list(data) == ["/**"] and list(data["/**"]) == ["ros__parameters"], \
        f"{path.name}: not in the /**: ros__parameters: form"
    return data["/**"]["ros__parameters"]


def _start(exe: str, log_dir: Path, params_file: Path | None = None) -> NodeProcess:
    """rostools.NodeProcess, with ``--params-file`` added to its command line."""
    if params_file is None:
        return NodeProcess(exe, log_dir=log_dir)
    popen = subprocess.Popen
    with pytest.MonkeyPatch.context() as m:
        m.setattr(subprocess, "Popen",
                  lambda args, **kw: popen([*args, "--params-file", str(params_file)], **kw))
        return NodeProcess(exe, log_dir=log_dir)


def _parameters(client: Client, proc: NodeProcess, names: list[str] | None = None) -> dict:
    """The node's parameters (all it declares, or ``names``) and their values; stops the node."""
    from rcl_interfaces.srv import ListParameters

    try:
        if names is None:
            names = list(client.call(ListParameters, f"/{proc.name}/list_parameters",
                                     ListParameters.Request(), timeout=30).result.names)
        values = client.get_parameters(proc.name, names, timeout=30)
    finally:
        code = proc.stop()
    assert code == 0 and "Traceback" not in proc.output(), proc.output()[-3000:]
    values = [parameter_value_to_python(v) for v in values]
    return {n: v if isinstance(v, (bool, int, float, str)) else list(v) for n, v in zip(names, values)}


@pytest.fixture(scope="module")
def client():
    c = Client("test_bringup")
    yield c
    c.close()


@pytest.fixture(scope="module")
def declared(client, tmp_path_factory) -> dict[str, dict]:
    """Every parameter each node declares, at its default (each started once, no file; all
    three at once, then asked one by one)."""
    logs = tmp_path_factory.mktemp("declared")
    procs = {exe: _start(exe, logs) for exe in NODES}
    try:
        return {exe: _parameters(client, proc) for exe, proc in procs.items()}
    finally:                      # the ones a failure left running
        for proc in procs.values():
            if proc.alive():
                proc.kill()


@pytest.mark.ros
@pytest.mark.parametrize("exe", NODES)
def test_params_file_holds_every_declared_parameter_at_its_default(exe, declared):
    """Every parameter in the file is declared, every declared one (but LEFT_OUT) is in the
    file, with the node's default value and type (a 12 where the node wants 12.0 would stop
    the node at start-up)."""
    file = _file_params(PARAMS / f"{exe}.yaml")
    defaults = {n: v for n, v in declared[exe].items() if n not in LEFT_OUT}
    assert sorted(set(file) - set(defaults)) == [], "in the file, not declared by the node"
    assert sorted(set(defaults) - set(file)) == [], "declared by the node, not in the file"
    differ = {n: (file[n], defaults[n]) for n in file
              if file[n] != defaults[n] or type(file[n]) is not type(defaults[n])}
    assert differ == {}, "(file, default) of the parameters whose default is another"


@pytest.mark.ros
@pytest.mark.parametrize("exe", NODES)
def test_node_started_with_params_file_has_its_values(exe, client, tmp_path):
    """Each node with ``--params-file`` (a copy with CHANGED's value) has every value of it."""
    name, value = CHANGED[exe]
    data = yaml.safe_load((PARAMS / f"{exe}.yaml").read_text())
    params = data["/**"]["ros__parameters"]
    assert params[name] != value
    params[name] = value
    copy_file = tmp_path / f"{exe}.yaml"
    copy_file.write_text(yaml.safe_dump(data))
    got = _parameters(client, _start(exe, tmp_path, copy_file), list(params))
    assert got == params


def test_parameter_files_are_not_robot_descriptions():
    """They live in config/params/, which no description name reaches; config/*.yaml (the
    descriptions, all of which setup.py installs to share/gravsnake/config) holds none."""
    from gravsnake_control.robot.description import description_path

    assert sorted(p.stem for p in PARAMS.glob("*.yaml")) == sorted(NODES)
    assert not set(NODES) & {p.stem for p in (ROOT / "config").glob("*.yaml")}
    for exe in NODES:
        assert description_path(exe) != PARAMS / f"{exe}.yaml"


# ---------------------------------------------------------------------- launch files
def _with_mode(expr: str, mode: str) -> bool:
    """Evaluate a use_sim_time expression with ``mode`` put in, as launch's eval would."""
    return bool(eval(expr.replace("$(var mode)", mode)))  # noqa: S307 - our own file


def _xml_launch() -> tuple[dict, dict, dict]:
    """(arguments -> default, lets -> value, nodes: exec -> {pkg, name, files, params})."""
    root = ET.parse(LAUNCH / "gravsnake.launch.xml").getroot()
    assert root.tag == "launch"
    args = {a.get("name"): a.get("default") for a in root.iter("arg")}
    lets = {a.get("name"): a.get("value") for a in root.iter("let")}
    nodes = {}
    for n in root.iter("node"):
        params = {p.get("name"): p.get("value") for p in n.iter("param") if p.get("name")}
        files = [p.get("from") for p in n.iter("param") if p.get("from")]
        nodes[n.get("exec")] = {"pkg": n.get("pkg"), "name": n.get("name"), "files": files,
                                "params": params}
    return args, lets, nodes


def _py_launch() -> tuple[dict, dict]:
    """(arguments -> default, and use_sim_time's expression; nodes: executable -> {pkg, name,
    files, params}) of the Python launch file, read with ast (``launch`` is not installed)."""
    tree = ast.parse((LAUNCH / "gravsnake.launch.py").read_text())
    const = lambda node: node.value if isinstance(node, ast.Constant) else ast.unparse(node)  # noqa: E731
    args, nodes = {}, {}
    for assign in ast.walk(tree):   # use_sim_time = PythonExpression([...]), as one string
        if isinstance(assign, ast.Assign) and ast.unparse(assign.targets[0]) == "use_sim_time":
            parts = assign.value.args[0].elts
            args["use_sim_time"] = "".join(const(p) if isinstance(p, ast.Constant) else f"$(var {p.id})"
                                           for p in parts)
    for call in ast.walk(tree):
        if not isinstance(call, ast.Call) or not isinstance(call.func, ast.Name):
            continue
        kw = {k.arg: k.value for k in call.keywords}
        if call.func.id == "DeclareLaunchArgument":
            args[const(call.args[0])] = const(kw["default_value"])
        elif call.func.id == "Node":
            files, params = [], {}
            for item in kw["parameters"].elts:
                if isinstance(item, ast.Dict):
                    params.update({const(k): ast.unparse(v) for k, v in zip(item.keys, item.values)})
                else:   # params_file("<node>")
                    files.append(const(item.args[0]))
            nodes[const(kw["executable"])] = {"pkg": const(kw["package"]), "name": const(kw["name"]),
                                              "files": files, "params": params}
    return args, nodes


@pytest.mark.ros
def test_launch_xml_names_what_exists(declared):
    args, lets, nodes = _xml_launch()
    assert args == LAUNCH_ARGS
    assert sorted(nodes) == sorted(NODES)
    share = "$(find-pkg-share gravsnake)/"
    for exe, node in nodes.items():
        assert node["pkg"] == "gravsnake" and node["name"] == exe
        assert (LIB / exe).is_file(), f"no executable {LIB / exe}"
        assert node["files"] == [f"{share}config/params/{exe}.yaml"]
        assert (ROOT / node["files"][0].removeprefix(share)).is_file()
        for name, value in node["params"].items():
            assert name in declared[exe], f"{exe} declares no parameter {name}"
            var = value.removeprefix("$(var ").removesuffix(")")
            assert var in args or var in lets, f"{exe}.{name}: {value} names no argument"
    # the launch argument defaults are the parameter files' values
    files = {**_file_params(PARAMS / "sim.yaml"), **_file_params(PARAMS / "sequencer.yaml")}
    assert {a: files[a] for a in args} == args
    # use_sim_time is true in fast mode only
    expr = lets["use_sim_time"].removeprefix("$(eval '").removesuffix("')").replace("\\'", "'")
    assert [_with_mode(expr, m) for m in ("realtime", "fast")] == [False, True]
    assert nodes["controller"]["params"]["use_sim_time"] == "$(var use_sim_time)"
    assert nodes["sequencer"]["params"]["use_sim_time"] == "$(var use_sim_time)"


def test_launch_py_is_the_xml_in_python():
    xml_args, _, xml_nodes = _xml_launch()
    args, nodes = _py_launch()
    expr = args.pop("use_sim_time")
    assert [_with_mode(expr, m) for m in ("realtime", "fast")] == [False, True]
    assert args == xml_args
    assert sorted(nodes) == sorted(xml_nodes)
    for exe, node in nodes.items():
        xml_node = xml_nodes[exe]
        assert (node["pkg"], node["name"]) == (xml_node["pkg"], xml_node["name"])
        assert node["files"] == [exe]
        assert sorted(node["params"]) == sorted(xml_node["params"])
        for name, value in node["params"].items():   # the same argument, by name
            var = xml_node["params"][name].removeprefix("$(var ").removesuffix(")")
            assert value == var, f"{exe}.{name}: {value} in Python, {var} in XML"


def test_package_xml_declares_the_launch_packages():
    from catkin_pkg.package import parse_package

    run = {d.name for d in parse_package(str(ROOT / "package.xml")).exec_depends}
    tree = ast.parse((LAUNCH / "gravsnake.launch.py").read_text())
    imported = {n.module.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    assert imported == {"launch", "launch_ros"}
    assert imported | {"launch_xml"} <= run


def test_setup_py_installs_params_and_launch_files():
    from distutils.core import run_setup   # runs setup.py to where setup() has its arguments

    cwd = os.getcwd()
    os.chdir(ROOT)
    try:
        dist = run_setup("setup.py", stop_after="init")
    finally:
        os.chdir(cwd)
    files = {f"{d}/{Path(f).name}" for d, fs in dist.data_files for f in fs}
    want = {f"share/gravsnake/config/params/{exe}.yaml" for exe in NODES}
    want |= {f"share/gravsnake/launch/gravsnake.launch.{ext}" for ext in ("xml", "py")}
    want |= {"share/gravsnake/config/dds/client.xml"}
    assert want <= files
    assert not {f"share/gravsnake/config/{exe}.yaml" for exe in NODES} & files


def test_venv_share_holds_params_and_launch_files():
    venv = ROOT / ".venv"
    assert Path(sys.prefix) == venv, \
        f"the tests run from {sys.prefix}, not this checkout's {venv}: run them with make test"
    share = venv / "share" / "gravsnake"
    for exe in NODES:
        assert (share / "config" / "params" / f"{exe}.yaml").is_file()
    for ext in ("xml", "py"):
        assert (share / "launch" / f"gravsnake.launch.{ext}").is_file()


def test_ros2_launch_finds_the_files_by_package_name(monkeypatch):
    """``ros2 launch gravsnake <file>`` looks for ``<file>`` with ``os.walk`` from the package's
    share directory (ros2launch's get_share_file_path_from_package), which follows no directory
    link: every launch file and parameter file must be found that way, once."""
    from ament_index_python.packages import get_package_share_directory

    monkeypatch.setenv("AMENT_PREFIX_PATH", sys.prefix)      # as .venv/setup.bash sets it
    share = get_package_share_directory("gravsnake")
    found: dict[str, list[str]] = {}
    for root, _dirs, files in os.walk(share):         # followlinks=False, as ros2launch
        for name in files:
            found.setdefault(name, []).append(os.path.join(root, name))
    for name in [p.name for p in (ROOT / "launch").glob("*.launch.*")] + [f"{exe}.yaml" for exe in NODES]:
        assert len(found.get(name, [])) == 1, f"ros2 launch finds {found.get(name)} for {name} under {share}"
    for name in ("gravsnake.launch.xml", "gravsnake.launch.py"):
        assert Path(found[name][0]).resolve() == (ROOT / "launch" / name).resolve()
    assert Path(found["controller.yaml"][0]).read_text() == (ROOT / "config" / "params" / "controller.yaml").read_text()


def test_quick_announcements_are_for_the_tool_alone(monkeypatch):
    """A tool's participant gets config/dds/client.xml (announced every 0.25 s) while it is
    created; afterwards the variable is gone (the nodes the tool starts keep Fast DDS's defaults),
    and a profile the user set is left as it is."""
    from gravsnake_control.ros.ros_util import PROFILE_VARIABLES, quick_announcements

    for v in PROFILE_VARIABLES:
        monkeypatch.delenv(v, raising=False)
    with quick_announcements():
        path = Path(os.environ[PROFILE_VARIABLES[0]])
        ns = {"p": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}
        lease = ET.parse(path).getroot().find("p:participant/p:rtps/p:builtin/p:discovery_config/"
                                              "p:leaseAnnouncement", ns)
        assert (int(lease.find("p:sec", ns).text), int(lease.find("p:nanosec", ns).text)) == (0, 250_000_000)
    assert not any(v in os.environ for v in PROFILE_VARIABLES)
    monkeypatch.setenv(PROFILE_VARIABLES[1], "/the/user's.xml")
    with quick_announcements():
        assert PROFILE_VARIABLES[0] not in os.environ
    assert os.environ[PROFILE_VARIABLES[1]] == "/the/user's.xml"
