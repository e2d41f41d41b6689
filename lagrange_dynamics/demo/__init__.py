"""The closed-loop demo: a simulated device, a setpoint source, and the run that compares them."""
