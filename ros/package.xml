<?xml version="1.0"?>
<!-- clfusion's ROS 1 package: launch files for the `clfusion ros` nodes (docs/ros.md).
     Nothing is built: the nodes are the clfusion Python package's, installed with pip;
     scripts/clfusion_ros runs `clfusion ros` from PATH. Put this folder on ROS_PACKAGE_PATH
     (or into a catkin workspace's src/) for `roslaunch clfusion classifier.launch`. -->
<package format="3">
  <name>clfusion</name>
  <version>0.1.0</version>
  <description>Multimodal continual learning for robots (exFeCAM): a classifying node over a
    clfusion model folder that predicts one JSON message per grasp window, learns new objects
    on the spot, and a replay publisher of recorded data.</description>
  <!-- a placeholder address: the project publishes none (docs/ros.md) -->
  <maintainer email="clfusion@example.invalid">the clfusion developers</maintainer>
  <license>MIT</license>

  <buildtool_depend>catkin</buildtool_depend>
  <exec_depend>rospy</exec_depend>
  <exec_depend>roslaunch</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
</package>
