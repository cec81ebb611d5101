"""rclpy nodes: one module per node, each a thin adapter over core/ and sim/."""
