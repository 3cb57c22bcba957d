<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>uesf_bringup</name>
  <version>0.1.0</version>
  <description>Configs, launch files, MCAP episode recording, bag replay, replay regression checks and orchestration for the UESF stack.</description>
  <maintainer email="uesf-maintainers@example.com">UESF maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>uesf_policy_node</exec_depend>
  <exec_depend>uesf_sim_bridge</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
