"""The algorithmic core: plain Python + numpy/scipy/open3d/opencv/pinocchio/sklearn. No ROS."""
