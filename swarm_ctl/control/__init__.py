"""Control laws: IBVS through the robot Jacobian, the predator-prey swarm term, saturation."""
