from glob import glob

from setuptools import find_packages, setup

package_name = "rig_sim"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", glob("config/*.yaml")),
    ],
    install_requires=["setuptools", "rig_bus"],
    zip_safe=True,
    maintainer="Hogan rig maintainers",
    maintainer_email="maintainers@hogan-rig.example.org",
    description="Simulated bench rig of Hogan 1987: pymunk two-link parallelogram arm, force joystick, rigid barrier, 12-bit A/D and D/A, LSI-11/23 timing",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "rig_sim = rig_sim.node:main",
        ],
    },
)
