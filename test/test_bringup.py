"""Bring-up: the venv's setup.bash, the nodes' parameter files, the launch files.

* ``source .venv/setup.bash`` gives a shell what sourcing a ROS install does (the ament index
  finds gravsnake in the venv, LD_LIBRARY_PATH holds the directories the wheels' re-exec hook
  adds), and sourcing it again adds nothing.
* ``config/params/<node>.yaml``: a node started with ``--params-file`` has the file's values,
  and each file holds every parameter its node declares, at the default (so they cannot drift),
  but for LEFT_OUT.
* ``launch/{gravsnake,hardware,bench}.launch.{xml,py}``, without ``launch`` (not in the wheels):
  the XML parses, the Python file is read with ``ast``; each pair declares the same arguments
  (``namespace`` among them) with the same defaults and starts the same nodes with the same
  parameters, each node in the namespace with its arm's clock; every executable, parameter file
  and parameter they name exists or is declared (but for the CANopen work's, PENDING_*).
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
NODES = ("sim", "controller", "sequencer", "hardware")
PARAMS = ROOT / "config" / "params"
LAUNCH = ROOT / "launch"
# Not in the files: use_sim_time is the launch files' mode; rclpy declares the other itself.
LEFT_OUT = {"use_sim_time", "start_type_description_service"}
# One value a node's copy of its file changes, to show the file is what the node reads.
CHANGED = {"sim": ("seed", 7), "controller": ("k", 10.0), "sequencer": ("settle_time", 0.5),
           "hardware": ("bus_channel", "can9")}
SHARE = "$(find-pkg-share gravsnake)/"
# Each launch/<stem>.launch.{xml,py}: its arguments and their defaults ("" namespace: the root).
LAUNCH_ARGS = {
    "gravsnake": {"namespace": "", "dynamics": "full", "mode": "realtime", "robot_description": "prototype",
                  "wing_box": ""},
    "hardware": {"namespace": "", "robot_description": "prototype", "bus_interface": "udp_multicast",
                 "bus_channel": "", "autostart": "false", "wing_box": ""},
}
LAUNCH_ARGS["bench"] = {**LAUNCH_ARGS["hardware"], "dynamics": "full"}
# What the launch files give the hardware node (all of its parameters they set).
HARDWARE_PARAMS = ("robot_description", "bus_interface", "bus_channel", "autostart")
# Nodes and parameters the checks above may not find yet (none: every one exists).
# Once they are all in the tree, emptying these makes a missing one an error.
PENDING_NODES: set = set()
PENDING_PARAMS: dict = {}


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
        return NodeProcess(exe, log_dir=log_dir, defaults=True)
    popen = subprocess.Popen
    with pytest.MonkeyPatch.context() as m:
        m.setattr(subprocess, "Popen",
                  lambda args, **kw: popen([*args, "--params-file", str(params_file)], **kw))
        return NodeProcess(exe, log_dir=log_dir, defaults=True)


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


def _xml_launch(stem: str) -> dict:
    """launch/<stem>.launch.xml as {args: name -> default, lets: name -> expression, nodes: exec ->
    {pkg, name, namespace, files, params, remaps}, includes: file -> {arg: value}}; a let's
    ``$(eval '...')`` is given as the expression inside it."""
    root = ET.parse(LAUNCH / f"{stem}.launch.xml").getroot()
    assert root.tag == "launch"
    args = {a.get("name"): a.get("default") for a in root.findall("arg")}
    lets = {a.get("name"): a.get("value").removeprefix("$(eval '").removesuffix("')").replace("\\'", "'")
            for a in root.findall("let")}
    nodes = {}
    for n in root.iter("node"):
        params = {p.get("name"): p.get("value") for p in n.iter("param") if p.get("name")}
        files = [p.get("from") for p in n.iter("param") if p.get("from")]
        nodes[n.get("exec")] = {"pkg": n.get("pkg"), "name": n.get("name"), "namespace": n.get("namespace"),
                                "files": files, "params": params,
                                "remaps": {r.get("from"): r.get("to") for r in n.iter("remap")}}
    includes = {i.get("file"): {a.get("name"): a.get("value") for a in i.findall("arg")}
                for i in root.iter("include")}
    return {"args": args, "lets": lets, "nodes": nodes, "includes": includes}


# What launch/*.launch.py's helper params_file(node) returns, as code
PARAMS_FILE = "PathJoinSubstitution([FindPackageShare('gravsnake'), 'config', 'params', node + '.yaml'])"


def _py_launch(stem: str) -> dict:
    """launch/<stem>.launch.py, read with ast (``launch`` is not installed), in the form of
    :func:`_xml_launch`: a LaunchConfiguration is ``$(var name)``, a PythonExpression bound to
    a variable is the let of that name, ``FindPackageShare(p)`` is ``$(find-pkg-share p)``, a
    bool is ``true``/``false``; an include's file is its XML counterpart's name."""
    tree = ast.parse((LAUNCH / f"{stem}.launch.py").read_text())
    funcs = {f.name: f for f in tree.body if isinstance(f, ast.FunctionDef)}
    if "params_file" in funcs:
        assert ast.unparse(funcs["params_file"].body[-1].value) == PARAMS_FILE
    bound = {ast.unparse(a.targets[0]): a.value for a in ast.walk(funcs["generate_launch_description"])
             if isinstance(a, ast.Assign)}
    lets = {}

    def value(node) -> str:
        if isinstance(node, ast.Constant):
            return {True: "true", False: "false"}.get(node.value, node.value) \
                if isinstance(node.value, bool) else str(node.value)
        if isinstance(node, ast.Name) and node.id in bound:
            target = bound[node.id]
            if isinstance(target, ast.Call) and ast.unparse(target.func) == "PythonExpression":
                lets[node.id] = "".join(value(p) for p in target.args[0].elts)
                return f"$(var {node.id})"
            return value(target)
        if isinstance(node, ast.Call):
            func, first = ast.unparse(node.func), node.args[0] if node.args else None
            if func == "LaunchConfiguration":
                return f"$(var {value(first)})"
            if func == "FindPackageShare":
                return f"$(find-pkg-share {value(first)})"
            if func == "params_file":
                return f"$(find-pkg-share gravsnake)/config/params/{value(first)}.yaml"
            if func == "PathJoinSubstitution":
                return "/".join(value(p) for p in first.elts)
            if func == "PythonLaunchDescriptionSource":
                return value(first).removesuffix(".launch.py") + ".launch.xml"
        return ast.unparse(node)

    args, nodes, includes = {}, {}, {}
    for call in ast.walk(tree):
        if not isinstance(call, ast.Call) or not isinstance(call.func, ast.Name):
            continue
        kw = {k.arg: k.value for k in call.keywords}
        if call.func.id == "DeclareLaunchArgument":
            args[value(call.args[0])] = value(kw["default_value"])
        elif call.func.id == "Node":
            files, params = [], {}
            for item in kw["parameters"].elts:
                if isinstance(item, ast.Dict):
                    params.update({value(k): value(v) for k, v in zip(item.keys, item.values)})
                else:
                    files.append(value(item))
            nodes[value(kw["executable"])] = {
                "pkg": value(kw["package"]), "name": value(kw["name"]),
                "namespace": value(kw["namespace"]) if "namespace" in kw else None, "files": files,
                "params": params, "remaps": {value(a): value(b) for a, b in
                                             (t.elts for t in kw["remappings"].elts)} if "remappings" in kw else {}}
        elif call.func.id == "IncludeLaunchDescription":
            passed = kw["launch_arguments"].func.value        # {...}.items()
            includes[value(call.args[0])] = {value(k): value(v) for k, v in zip(passed.keys, passed.values)}
    return {"args": args, "lets": lets, "nodes": nodes, "includes": includes}


def _included(path: str) -> str:
    """The stem of an included launch file named by its share path."""
    assert path.startswith(f"{SHARE}launch/") and path.endswith(".launch.xml"), path
    return path.removeprefix(f"{SHARE}launch/").removesuffix(".launch.xml")


def _all_nodes(stem: str) -> dict:
    """The nodes launch/<stem>.launch.xml starts, its includes' too."""
    launch = _xml_launch(stem)
    nodes = dict(launch["nodes"])
    for path in launch["includes"]:
        more = _all_nodes(_included(path))
        assert not set(more) & set(nodes), f"{stem} starts {set(more) & set(nodes)} twice"
        nodes.update(more)
    return nodes


def _var(value: str) -> str | None:
    """``name`` of a value ``$(var name)``, else None (a literal)."""
    return value.removeprefix("$(var ").removesuffix(")") if value.startswith("$(var ") else None


def test_every_launch_file_has_its_pair():
    found = sorted(p.name for p in LAUNCH.glob("*.launch.*"))
    assert found == sorted(f"{stem}.launch.{ext}" for stem in LAUNCH_ARGS for ext in ("py", "xml"))


@pytest.mark.parametrize("stem", LAUNCH_ARGS)
def test_launch_py_is_the_xml_in_python(stem):
    """The same arguments and defaults, the same lets, the same nodes with the same parameters,
    namespace and remappings, the same includes with the same arguments."""
    xml, py = _xml_launch(stem), _py_launch(stem)
    assert py["args"] == xml["args"]
    assert py["lets"] == xml["lets"]
    assert sorted(py["nodes"]) == sorted(xml["nodes"])
    for exe, node in py["nodes"].items():
        assert node == xml["nodes"][exe], exe
    assert py["includes"] == xml["includes"]


@pytest.mark.parametrize("stem", LAUNCH_ARGS)
def test_launch_arguments_and_the_namespace(stem):
    """Each file's arguments and defaults (``namespace`` "" = the root); every node it starts
    itself is in ``namespace`` and remaps /clock to the relative ``clock`` (the arm's clock: /clock
    in the root); an include passes each argument of the included file on, by name, from an
    argument declared here with the same default."""
    launch = _xml_launch(stem)
    assert launch["args"] == LAUNCH_ARGS[stem]
    for exe, node in launch["nodes"].items():
        assert node["namespace"] == "$(var namespace)", exe
        assert node["remaps"] == {"/clock": "clock"}, exe
    for path, passed in launch["includes"].items():
        inner = _xml_launch(_included(path))["args"]
        assert passed == {a: f"$(var {a})" for a in inner}
        assert {a: launch["args"][a] for a in inner} == inner


def test_launch_modes_and_the_bus():
    """gravsnake: use_sim_time on the controller and the sequencer in fast mode only.
    hardware and bench: they run on the wall clock; the hardware node gets the description and
    the bus; the bench's sim plays the CANopen devices on that bus, in real time."""
    gravsnake = _xml_launch("gravsnake")
    assert [_with_mode(gravsnake["lets"]["use_sim_time"], m) for m in ("realtime", "fast")] == [False, True]
    for exe in ("controller", "sequencer"):
        assert gravsnake["nodes"][exe]["params"]["use_sim_time"] == "$(var use_sim_time)"
    for stem in ("hardware", "bench"):
        nodes = _all_nodes(stem)
        assert [nodes[exe]["params"]["use_sim_time"] for exe in ("controller", "sequencer")] == ["false"] * 2
        assert nodes["hardware"]["params"] == {a: f"$(var {a})" for a in HARDWARE_PARAMS}
    sim = _xml_launch("bench")["nodes"]["sim"]["params"]
    assert {p: sim[p] for p in ("interface", "mode", "bus_interface", "bus_channel")} == {
        "interface": "canopen", "mode": "realtime", "bus_interface": "$(var bus_interface)",
        "bus_channel": "$(var bus_channel)"}
    assert sorted(_all_nodes("bench")) == sorted(["sim", *_all_nodes("hardware")])


@pytest.mark.ros
@pytest.mark.parametrize("stem", LAUNCH_ARGS)
def test_launch_xml_names_what_exists(stem, declared):
    """Every executable, parameter file and parameter a launch file names exists or is declared
    (but for PENDING_NODES and PENDING_PARAMS), every value is an argument, a let or a literal,
    every argument but ``namespace`` is some node's parameter, and one given as a parameter has
    that parameter's value in the node's file as its default."""
    launch = _xml_launch(stem)
    for exe, node in _all_nodes(stem).items():
        assert node["pkg"] == "gravsnake" and node["name"] == exe
        assert node["files"] == [f"{SHARE}config/params/{exe}.yaml"]
        file = ROOT / node["files"][0].removeprefix(SHARE)
        pending = exe in PENDING_NODES      # each of its two checked once it exists
        assert (LIB / exe).is_file() or pending and not (LIB / exe).exists(), f"no executable {LIB / exe}"
        assert file.is_file() or pending and not file.exists(), f"no parameter file {file}"
        values = _file_params(file) if file.is_file() else {}
        for name, value in node["params"].items():
            if exe in declared:          # (the hardware node is not started here)
                assert name in declared[exe] or name in PENDING_PARAMS.get(exe, ()), \
                    f"{exe} declares no parameter {name}"
            var = _var(value)            # (an included file's arguments are this one's: the test above)
            assert var is None or var in launch["args"] or var in launch["lets"], \
                f"{exe}.{name}: {value} names no argument"
            if var in launch["args"] and name in values:     # the launch default is the file's value
                expected = values[name]
                if isinstance(expected, bool):               # a launch argument is a string
                    expected = "true" if expected else "false"
                assert expected == launch["args"][var], f"{exe}.{name}"
    given = {_var(v) for node in _all_nodes(stem).values() for v in node["params"].values()}
    assert set(launch["args"]) - {"namespace"} <= given, "an argument no node gets"


def test_package_xml_declares_the_launch_packages():
    from catkin_pkg.package import parse_package

    run = {d.name for d in parse_package(str(ROOT / "package.xml")).exec_depends}
    for stem in LAUNCH_ARGS:
        tree = ast.parse((LAUNCH / f"{stem}.launch.py").read_text())
        imported = {n.module.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
        assert imported == {"launch", "launch_ros"}, stem
    assert {"launch", "launch_ros", "launch_xml"} <= run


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
    want |= {f"share/gravsnake/launch/{stem}.launch.{ext}" for stem in LAUNCH_ARGS for ext in ("xml", "py")}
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
    for stem in LAUNCH_ARGS:
        for ext in ("xml", "py"):
            assert (share / "launch" / f"{stem}.launch.{ext}").is_file(), f"{stem}.launch.{ext}: run make setup"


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
    for stem in LAUNCH_ARGS:
        for name in (f"{stem}.launch.xml", f"{stem}.launch.py"):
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
