"""cleaning_cell: a closed-loop bimanual robotic cleaning cell (ROS 2 Jazzy, Python)."""
__version__ = '0.1.0'
