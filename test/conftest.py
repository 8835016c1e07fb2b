"""Test session set-up: an isolated ROS 2 domain per session, localhost discovery only.

Two test sessions on one machine never hear each other: each reserves a free
ROS_DOMAIN_ID with domain_coordinator (a bound port per id) for its whole duration,
and discovery stays on this host. Child processes (the nodes under test) inherit both.
"""

import os

import pytest

_reservation = None


def pytest_configure(config):
    global _reservation
    from domain_coordinator import domain_id

    _reservation = domain_id()
    os.environ["ROS_DOMAIN_ID"] = str(_reservation.__enter__())
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    os.environ.setdefault("RCUTILS_COLORIZED_OUTPUT", "0")


def pytest_unconfigure(config):
    if _reservation is not None:
        _reservation.__exit__(None, None, None)


# ------------------------------------------------- two workers: `make test` runs pytest-xdist
# with -n 2 --dist loadgroup. The tests that start ROS nodes form one group and run one at a
# time on one worker, as they would alone: their nodes' timing is what they test. The others
# are grouped by module (a module's fixtures start once) and go to whichever worker is free, in
# the idle scheduling class: beside the ROS group they take the CPU it leaves, and never hold
# up its nodes; once it is done they use both cores. Tests marked lockstep start nodes that run
# in lock-step only (the sim's fast mode: the same trajectory at any load) and time nothing by
# the wall clock: they are grouped by module too and run at nice 10, where a starved step just
# waits (the idle class could starve one past the sim's lockstep_timeout while a test burns both
# cores). Each worker has its own ROS domain (pytest_configure). Without xdist the groups mean
# nothing.
_WORKER = os.environ.get("PYTEST_XDIST_WORKER")
_colcon_groups: set = set()       # groups of the selected tests that need the colcon build
_colcon_module = None
_mode = "normal"         # this worker's scheduling: normal, idle (SCHED_IDLE) or lockstep
# 10, not 0: at equal priority a lock-step run takes CPU the real-time tests' nodes need on time
LOCKSTEP_NICE = 10


def group_of(item) -> str:
    """The item's xdist group: its own xdist_group mark, else 'ros' for a test marked ros (and
    not lockstep), else 'unit:' and its module's file name."""
    marks = [m.args[0] if m.args else m.kwargs.get("name", "default") for m in item.iter_markers("xdist_group")]
    if marks:
        return "_".join(sorted(map(str, marks)))
    if item.get_closest_marker("ros") and not item.get_closest_marker("lockstep"):
        return "ros"
    return "unit:" + item.nodeid.split("::")[0].rsplit("/", 1)[-1]


def pytest_collection_modifyitems(config, items):
    for item in items:
        if not any(item.iter_markers("xdist_group")):
            item.add_marker(pytest.mark.xdist_group(group_of(item)))


def pytest_collection_finish(session):
    """Find the tests that need the colcon build (test_workspace.py); outside xdist, start it now."""
    global _colcon_module
    for item in session.items:
        if "colcon_ws" in getattr(item, "fixturenames", ()):
            _colcon_groups.add(group_of(item))
            _colcon_module = item.module
    if _colcon_module is not None and _WORKER is None:
        _colcon_module.start_colcon_build()


def pytest_runtest_setup(item):
    global _mode
    if _WORKER is None:
        return
    group = group_of(item)
    if group in _colcon_groups:    # this worker runs the colcon tests: their build starts with it
        _colcon_module.start_colcon_build()
    mode = "lockstep" if item.get_closest_marker("lockstep") else ("idle" if group.startswith("unit:") else "normal")
    if mode != _mode and hasattr(os, "SCHED_IDLE"):     # Linux; elsewhere the groups just run side by side
        try:
            os.sched_setscheduler(0, os.SCHED_IDLE if mode == "idle" else os.SCHED_OTHER, os.sched_param(0))
            if mode != "idle":
                os.setpriority(os.PRIO_PROCESS, 0, LOCKSTEP_NICE if mode == "lockstep" else 0)
        except PermissionError:
            pytest.fail(f"{item.nodeid} (group {group}) on a worker that ran the idle or lockstep tests, "
                        "and this user may not raise its priority again: run with -n 2 --dist loadgroup")
        _mode = mode


def pytest_report_header(config):
    return f"ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID')} ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST"


@pytest.fixture
def ros_context():
    """A fresh rclpy context per test (rclpy's own tests do the same)."""
    import rclpy
    from rclpy.context import Context

    ctx = Context()
    rclpy.init(context=ctx)
    yield ctx
    rclpy.try_shutdown(context=ctx)


# ------------------------------------------------------- the robot and the wing box, read once
@pytest.fixture(scope="session")
def proto():
    """The prototype's description (config/robots/prototype.yaml)."""
    from gravsnake_control.robot.description import load_description
    return load_description("prototype")


@pytest.fixture(scope="session")
def small():
    """The small wing box (config/wing_boxes/small_wing.yaml)."""
    from gravsnake_control.geometry.wing_box import load_wing_box
    return load_wing_box("small_wing")

