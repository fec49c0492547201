"""The closed loop: the numpy reference step, the compiled step, metrics."""
