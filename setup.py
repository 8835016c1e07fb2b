from glob import glob

from setuptools import find_packages, setup

package_name = "gravsnake"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(include=["gravsnake_control", "gravsnake_control.*", "gravsnake_sim", "gravsnake_sim.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", glob("config/*.yaml")),   # robot descriptions
        ("share/" + package_name + "/config/wing_boxes", glob("config/wing_boxes/*.yaml")),
        ("share/" + package_name + "/config/params", glob("config/params/*.yaml")),  # one a node
        ("share/" + package_name + "/config/campaigns", glob("config/campaigns/*.yaml")),  # gravsnake campaign
        ("share/" + package_name + "/config/dds", glob("config/dds/*.xml")),   # a tool's participant
        ("share/" + package_name + "/config/canopen", glob("config/canopen/*.eds")),   # the devices' data sheets
        ("share/" + package_name + "/launch", glob("launch/*.launch.*")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="gravsnake developers",
    maintainer_email="dev@gravsnake.invalid",
    description="Closed-loop deployment of a gravity-assisted underactuated snake arm",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            # ros2 run gravsnake <name>: installed in <prefix>/lib/gravsnake (setup.cfg)
            "sim = gravsnake_sim.sim_node:main",
            "controller = gravsnake_control.ros.controller_node:main",
            "sequencer = gravsnake_control.ros.sequencer_node:main",
            "hardware = gravsnake_control.ros.hardware_node:main",
            "urdf = gravsnake_control.robot.urdf:main",
            # the command-line client: gravsnake deploy / fold / analyze
            "gravsnake = gravsnake_control.app.cli:main",
        ],
    },
)
