"""Operation-parameter selection by Gaussian-process regression (§VIII), ROS-free: the learned
space and its bounds (space), the GP and the exploitation rule (gp), a campaign of experiments
kept in a file (campaign), one experiment's stroke and its C_p (experiment), and the outputs
(report: learned parameters YAML, table, plots)."""
