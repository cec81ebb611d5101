"""The closed loop (§I, §VI-VII): the job sequencer (observe, plan setups, present, clean,
observe, replan) and the one executor of a pass plan, both ROS-free behind small ports."""
