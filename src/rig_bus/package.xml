<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>rig_bus</name>
  <version>0.1.0</version>
  <description>What the rig's nodes share about the bus: the Fast DDS transport profiles (loopback only by default, named interfaces in multi-host mode) and the start-up check of the addresses a node's DDS participant is bound to</description>
  <maintainer email="maintainers@hogan-rig.example.org">Hogan rig maintainers</maintainer>
  <license>Apache-2.0</license>
  <test_depend>python3-pytest</test_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
