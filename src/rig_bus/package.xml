<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>rig_bus</name>
  <version>0.1.0</version>
  <description>What the rig's nodes and the lab share about the bus: topic names, QoS profiles, the torque command's sample-stamp codec, the controller state's layout, the config lookup and params-file reader, the nodes' main() runner, the declarative parameter specs' machinery, the Fast DDS transport profiles (loopback only by default, named interfaces in multi-host mode) and the start-up check of the addresses a node's DDS participant is bound to</description>
  <maintainer email="maintainers@hogan-rig.example.org">Hogan rig maintainers</maintainer>
  <license>Apache-2.0</license>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <test_depend>python3-pytest</test_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
