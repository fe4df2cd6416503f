"""Collision: the planning checker (spheres against an SDF) and its precise tiers; the ground truth (FCL meshes)."""
