"""The reference DiffusionSeeder (CoRL 2024): depth-conditioned DDPM over 32 x 7 joint trajectories.

torch is imported by the modules of this package (``config`` and ``normalise`` excepted) and by nothing
outside it but ``benchmark.planners.diffusion`` and ``pipelines.train``, so ``import benchmark`` stays light.
"""
