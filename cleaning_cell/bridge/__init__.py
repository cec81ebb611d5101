"""ROS-free parts of the KUKA bridge (nodes/kuka_bridge.py): the stacks' interface names and the
contact streaming controller (path IK reference, oscillation overlay x = F / S, admittance on the
measured pressing force)."""
