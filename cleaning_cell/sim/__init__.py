"""The PyBullet cell: two LBR iiwa, the part, the RGB-D camera, stain and abrasion. No ROS."""
