"""The single-track car: dynamics, robot model (footprint, observation) and the CarMaze env."""
