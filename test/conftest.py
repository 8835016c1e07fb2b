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


def pytest_collection_finish(session):
    """Start the colcon build in the background if a selected test needs it (test_workspace.py)."""
    for item in session.items:
        if "colcon_ws" in getattr(item, "fixturenames", ()):
            item.module.start_colcon_build()
            return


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
    from gravsnake_control.description import load_description
    return load_description("prototype")


@pytest.fixture(scope="session")
def small():
    """The small wing box (config/wing_boxes/small_wing.yaml)."""
    from gravsnake_control.wing_box import load_wing_box
    return load_wing_box("small_wing")

