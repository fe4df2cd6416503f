"""The reference DiffusionSeeder (CoRL 2024): depth-conditioned DDPM over 32 x 7 joint trajectories.

It depends on :mod:`datagen` only. torch (the ``learn`` extra) is imported by the modules of this
package (``config`` and ``normalise`` excepted); ``benchmark.planners.diffusion`` imports it lazily, so
``import benchmark`` and ``import datagen`` stay light.
"""
