<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>lyapet_ros</name>
  <version>0.1.0</version>
  <description>Lyapunov event-triggered control with a known convergence rate (Proskurnikov and Mazo): CLF designs, triggering rules, an offline simulator, and ROS 2 trigger-monitor and traffic-meter nodes that publish controls only on events.</description>
  <maintainer email="maintainers@lyapet.dev">lyapet maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>lyapet_plant_sim</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>

  <exec_depend>python3-threadpoolctl</exec_depend>
  <exec_depend>python3-mcap-pip</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ament_index_python</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-control-pip</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
