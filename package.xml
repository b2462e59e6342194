<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>lqgame_ros</name>
  <version>0.1.0</version>
  <description>Feedback Nash equilibria of discrete-time N-player linear-quadratic games: a ROS-free numerical core and a distributed ROS 2 runtime (plant, one process per player, MCAP recorder).</description>
  <maintainer email="maintainers@users.noreply.example">lqgame_ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- ROS 2 -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>

  <!-- Python, by rosdep key -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <!-- MCAP recordings: the rosdep key mcap-ros2-support installs the PyPI packages mcap-ros2-support
       and (as its dependency) mcap with pip; mcap itself has no rosdep key. Without rosdep:
       python3 -m pip install mcap==1.6.0 mcap-ros2-support==0.6.0 -->
  <exec_depend>mcap-ros2-support</exec_depend>
  <!-- optional, the compiled recursion for small games (lqgame_ros/core/_jit.py): python3-numba -->

  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-pytest-timeout</test_depend>
  <!-- the independent reader of recordings in the tests (pip: rosbags) -->
  <test_depend>python3-rosbags-pip</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
