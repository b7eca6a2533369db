<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>atr_ros</name>
  <version>0.1.0</version>
  <description>Correlation-based automatic target recognition for swarmed UAVs: a detector node that
    correlates camera images with templates projected from 3-D target models (dual complementary
    decision statistic), a fusion node that merges soft scores of several UAVs, a scenario simulator,
    MCAP bag tools and ROC evaluation.</description>
  <maintainer email="atr-ros@example.com">atr_ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- Every key is a rosdep key of ros/rosdistro (test/test_rosdep_keys.py checks them against
       the entries recorded in test/data/rosdep/) and every one is used: imported by atr_ros, or
       read by its launch files; `rosdep install` (README, "Building in a ROS 2 workspace")
       installs them all. -->

  <!-- ROS packages the nodes and tools import -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>rosidl_parser</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <!-- the optional atr/detections3d output (publish_detection3d) -->
  <exec_depend>vision_msgs</exec_depend>

  <!-- launch/*.launch.xml with ros2 launch: the XML front-end, <node>, $(find-pkg-share) -->
  <exec_depend>ros2launch</exec_depend>
  <exec_depend>launch_xml</exec_depend>
  <exec_depend>launch_ros</exec_depend>

  <!-- Python packages -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-trimesh-pip</exec_depend>
  <exec_depend>python3-skimage</exec_depend>
  <!-- threadpoolctl, which rosdistro has no key for: scikit-learn requires it (Debian/Ubuntu and
       pip alike), so its key installs it -->
  <exec_depend>python3-sklearn</exec_depend>
  <!-- the one rosdep key that installs the `mcap` library (rosdistro has no key for mcap
       itself; the pip package mcap-ros2-support requires mcap) -->
  <exec_depend>mcap-ros2-support</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-rosbags-pip</test_depend>
  <test_depend>python3-colcon-common-extensions</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
