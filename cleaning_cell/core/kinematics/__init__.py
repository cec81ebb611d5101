"""Robots and reachability (§IV): models, tool IK, reach tests, which serves which."""
