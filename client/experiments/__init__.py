"""The lesson's experiments, each over a real socket to an emulated (or real) controller."""
