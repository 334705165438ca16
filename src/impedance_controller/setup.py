from glob import glob

from setuptools import find_packages, setup

package_name = "impedance_controller"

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
    description="Hogan's impedance control law (eq. 23, errata fixed) with end-point force feedback, no inverse kinematics",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "impedance_controller = impedance_controller.node:main",
        ],
    },
)
