"""clfusion under ROS 1: the classifying node, on-the-spot learning, replay publishers, bags.

The ``clfusion ros`` commands (:mod:`clfusion.cli.ros`) import rospy only when one of them
runs, so ``clfusion --help`` and ``clfusion list`` stay fast on a machine without ROS. The
pure parts (message decoding, grasp windows, writing windows as a manifest folder) import no
ROS package and are tested without a roscore; the nodes are tested on a real one
(``docs/ros.md``).
"""
