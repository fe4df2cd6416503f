# The paper's n_trajs ablation (DiffusionSeeder, CoRL 2024): 1 / 4 / 12 / 32 samples at the default
# 50 iterations, run by `make bench-ntrajs` (depth) into results/ntrajs. Entries as in runs/paper.yaml.
- {planner: diffusion-paper, checkpoint: true, args: {n_trajs: 1}}
- {planner: diffusion-paper, checkpoint: true, args: {n_trajs: 4}}
- {planner: diffusion-paper, checkpoint: true, args: {n_trajs: 12}}
- {planner: diffusion-paper, checkpoint: true, args: {n_trajs: 32}}
