# The paper's comparison (DiffusionSeeder, CoRL 2024), run in this order by
# `seeder-bench run-all --runs runs/paper.yaml ... [--checkpoint MODEL]` (`make bench`).
# An entry: planner (as `run --planner`), args (its `--planner-arg`s), checkpoint: true (gets
# checkpoint=MODEL; skipped when the model file does not exist).

# the floor, cuRobo-1 / cuRobo-10, BIT*, the expert
- {planner: linear}
- {planner: optimizer}
- {planner: optimizer, args: {attempts: 10}}
- {planner: bitstar}
- {planner: expert}
# the paper's IK-free seeder at three iteration budgets and with early stop
- {planner: diffusion-paper, checkpoint: true, args: {iters: 25}}
- {planner: diffusion-paper, checkpoint: true, args: {iters: 50}}
- {planner: diffusion-paper, checkpoint: true, args: {iters: 200}}
- {planner: diffusion-paper, checkpoint: true, args: {iters: 50, early_stop: true}}
# the default: goal-IK inpainting with early stop; and goal IK with every iteration run
- {planner: diffusion, checkpoint: true}
- {planner: diffusion, checkpoint: true, args: {early_stop: false}}
# the samples alone
- {planner: diffusion-only, checkpoint: true}
