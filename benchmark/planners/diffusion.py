"""The DiffusionSeeder planners: ``diffusion`` (samples as seeds for the trajectory optimizer, configured as
measured best), ``diffusion-paper`` (the same as the paper configures it) and ``diffusion-only`` (the samples
alone, as the paper's "without the optimizer" table).

``checkpoint=`` is a training checkpoint (``seeder-data train``) or its model export (``seeder-data
export-model``: EMA weights, model config and normalisation only); both are read weights-only.

The seeder is conditioned on the query's first view (it was trained on one view per sample). The
optimizer plans on the observation's ESDF (depth mode) or the true primitives (mesh mode). The paper's
planner solves no IK: the seeds' last waypoints and the optimizer's goal cost find the goal. With
``goal_ik=True`` (``diffusion``'s default) the planner solves the goal's IK itself (as ``optimizer``
does) and the samples are inpainted between the start and those solutions.
"""

from __future__ import annotations

import os
import time

import numpy as np

from benchmark.observation import plan_in_world
from benchmark.protocol import Plan, PlanError, Query, no_solution
from benchmark.registry import forwards

# Where `make train` writes the model: the project folder's models/, whatever the working folder.
DEFAULT_CHECKPOINT = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))),
                                  "models", "diffusion.pt")


class _Diffusion:
    """Shared part: the loaded seeder and sampling from the query's first view."""

    def __init__(self, checkpoint: str = DEFAULT_CHECKPOINT, n_trajs: int = 12, denoise_steps: int = 5,
                 device: str | None = None, threads: int = 1):
        from diffusion.checkpoint import CheckpointError
        from diffusion.seeder import Seeder

        if checkpoint == DEFAULT_CHECKPOINT and not os.path.exists(checkpoint):
            raise CheckpointError(f"no model at the default checkpoint {checkpoint} (`make train` writes it); "
                                  "pass --planner-arg checkpoint=PATH for another")
        self.n_trajs, self.denoise_steps = int(n_trajs), int(denoise_steps)
        if self.n_trajs < 1:
            raise ValueError(f"n_trajs must be >= 1, got {n_trajs}")
        self.seeder = Seeder.load(checkpoint, device=device, threads=int(threads))
        self.seeder.schedule.timesteps(self.denoise_steps)  # fail now, not on the first query

    def _samples(self, query: Query, goal_q: np.ndarray | None = None) -> tuple[np.ndarray, float]:
        if not query.views:  # mesh mode on a problem no kept view shows
            raise PlanError("no_view", "the diffusion seeder needs a depth view: the query has none")
        t0 = time.perf_counter()
        q = self.seeder.sample(query.views[0], query.start_q, query.goal_pose, n=self.n_trajs,
                               steps=self.denoise_steps, rng=np.random.default_rng(query.seed), goal_q=goal_q)
        return q, time.perf_counter() - t0


class _Seeded(_Diffusion):
    def __init__(self, iters: int = 50, voxel: float = 0.015, goal_ik: bool = False, early_stop: bool = False,
                 occlusion: bool = True, **kw):
        super().__init__(**kw)
        self.iters, self.voxel, self.occlusion = int(iters), float(voxel), bool(occlusion)
        self.goal_ik, self.early_stop = bool(goal_ik), bool(early_stop)

    def plan(self, query: Query) -> Plan:
        return plan_in_world(query, lambda world: self._solve(query, world), self.voxel, self.occlusion)

    def _solve(self, query: Query, world) -> tuple[np.ndarray, float, dict[str, float]]:
        from datagen.collision.planning import PlanningChecker
        from datagen.planning.expert import ExpertConfig, refine, start_invalid
        from datagen.planning.optimizer import OptimizerConfig
        from datagen.robot.ik import goal_solutions, no_goal_reason

        checker = PlanningChecker(world, query.robot)
        phases = {}
        if why := start_invalid(checker, query.start_q):
            raise no_solution(why)
        goal_q = None
        if self.goal_ik:
            t0 = time.perf_counter()
            rng = np.random.default_rng(query.seed)
            # sample i ends at solution i mod G: solutions past n_trajs would go unused
            goal_q = goal_solutions(query.robot, query.goal_pose, checker, rng, max_solutions=self.n_trajs)
            phases["ik"] = time.perf_counter() - t0
            if len(goal_q) == 0:
                raise no_solution(no_goal_reason(query.robot, query.goal_pose, checker, rng))
        seeds, t_sample = self._samples(query, goal_q)
        t0 = time.perf_counter()
        config = ExpertConfig(optimizer=OptimizerConfig(iterations=self.iters))
        traj, why = refine(seeds, query.start_q, query.goal_pose, checker, query.robot, config,
                           early_stop=self.early_stop)
        phases.update(encode_sample=t_sample, optimize=time.perf_counter() - t0)
        if traj is None:
            raise no_solution(f"from {len(seeds)} seeds: {why}")
        return traj.q, traj.dt, phases


class _SamplesOnly(_Diffusion):
    def plan(self, query: Query) -> Plan:
        from datagen.planning.timing import choose_dt

        q, t_sample = self._samples(query)
        err = np.linalg.norm(query.robot.ee_pose(q[:, -1])[:, :3] - np.asarray(query.goal_pose)[:3], axis=1)
        best = q[int(np.argmin(err))]
        return Plan(best, float(choose_dt(best, query.robot.limits)), {"encode_sample": t_sample})


@forwards(_Seeded)
def diffusion(checkpoint: str = DEFAULT_CHECKPOINT, n_trajs: int = 4, denoise_steps: int = 2, iters: int = 50,
              goal_ik: bool = True, early_stop: bool = True, **args):
    """DiffusionSeeder as we measure it best (docs/diffusion.md, "The default planner"): ``n_trajs`` DDIM
    samples (``denoise_steps``) inpainted between the start and the planner's own goal IK (``goal_ik``),
    refined by at most ``iters`` optimizer iterations, stopping at the first acceptable seed as the expert
    does (``early_stop``). ``diffusion-paper`` is the paper's IK-free variant (12 samples, every iteration)."""
    return _Seeded(checkpoint=checkpoint, n_trajs=n_trajs, denoise_steps=denoise_steps, iters=iters,
                   goal_ik=goal_ik, early_stop=early_stop, **args)


@forwards(_Seeded)
def diffusion_paper(checkpoint: str = DEFAULT_CHECKPOINT, n_trajs: int = 12, denoise_steps: int = 5, iters: int = 50,
                    early_stop: bool = False, **args):
    """DiffusionSeeder as the paper runs it: no IK (the seeds' last waypoints and the optimizer's goal cost find
    the goal), all ``iters`` optimizer iterations and the best seed kept (``early_stop=True``: the first
    acceptable one)."""
    if "goal_ik" in args:
        raise ValueError("diffusion-paper solves no IK; the goal-IK variant is --planner diffusion")
    return _Seeded(checkpoint=checkpoint, n_trajs=n_trajs, denoise_steps=denoise_steps, iters=iters,
                   goal_ik=False, early_stop=early_stop, **args)


@forwards(_SamplesOnly)
def diffusion_only(checkpoint: str = DEFAULT_CHECKPOINT, n_trajs: int = 12, denoise_steps: int = 5, **args):
    """DiffusionSeeder samples alone: the one whose last waypoint is nearest the goal position."""
    return _SamplesOnly(checkpoint=checkpoint, n_trajs=n_trajs, denoise_steps=denoise_steps, **args)
