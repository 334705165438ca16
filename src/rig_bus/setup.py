from setuptools import find_packages, setup

package_name = "rig_bus"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    # The profile travels inside the Python package (found next to dds.py, editable or installed)
    # and in share/ for people who point Fast DDS at it from a ROS install.
    package_data={package_name: ["*.xml"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", ["rig_bus/fastdds_loopback.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="Hogan rig maintainers",
    maintainer_email="maintainers@hogan-rig.example.org",
    description=("What the rig's nodes share about the bus: topics, QoS, stamp codec, state layout, config lookup, "
                 "node runner, parameter specs, Fast DDS profiles and the bound-address check"),
    license="Apache-2.0",
)
