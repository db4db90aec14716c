"""Stage 4: the control loop: controller, chatter guard, trajectories, simulation, run log."""
