"""The world: scenes of primitives, their signed distance, and the problems, trajectories and views of stages."""
