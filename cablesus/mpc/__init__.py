"""The predictive controller: its OCP, real-time iteration and ipopt baseline on the generated prediction
model, the planner's compiled functions, and the sampled-data closed loop."""
