"""Command-line tools (no ROS): part preparation and the like."""
