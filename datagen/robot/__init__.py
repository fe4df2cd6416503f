"""The robot, at the bottom: transforms, the Franka's kinematic model, its spheres, trajectory derivatives, IK."""
