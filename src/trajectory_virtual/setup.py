from glob import glob

from setuptools import find_packages, setup

package_name = "trajectory_virtual"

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
    description="Streams the virtual position x0 of an impedance controller (circle, fixed point, line)",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "trajectory_virtual = trajectory_virtual.node:main",
        ],
    },
)
