"""Planning-collision figures: the fused numba cost + gradient against a torch-autograd version of
the same cost (its baseline; that path may serve CUDA later), and configuration checks per second."""

import time

import numpy as np

from datagen.collision.planning import PlanningChecker
from datagen.robot.model import default_robot
from datagen.world.scene import Cuboid, Cylinder, Scene
from datagen.world.sdf import BOX
from perf import bench, median_time


def bench_scene(rng: np.random.Generator) -> Scene:
    """15 primitives (10 boxes, 5 cylinders) around the arm's workspace."""
    def pos():
        return rng.uniform([0.2, -0.6, 0.0], [0.8, 0.6, 0.8])

    cubs = [Cuboid(pos(), rng.uniform(0.05, 0.3, 3), rng.normal(size=4)) for _ in range(10)]
    cyls = [Cylinder(pos(), rng.uniform(0.03, 0.1), rng.uniform(0.05, 0.3), rng.normal(size=4)) for _ in range(5)]
    return Scene.from_primitives("bench", cubs, cyls)


class TorchCost:
    """The planning checker's trajectory cost in torch, gradient by autograd.

    Same definition as :meth:`PlanningChecker.trajectory_cost` (waypoints + midpoints, union SDF of
    boxes and cylinders, quadratic-then-linear hinge, self pairs) without a broad phase.
    """

    def __init__(self, checker: PlanningChecker, device: str = "cpu"):
        import torch

        self.torch = torch
        t = lambda a, dt=torch.float64: torch.as_tensor(np.asarray(a), dtype=dt, device=device)  # noqa: E731
        robot, s, p = checker.robot, checker.spheres, checker.primitives
        self.origin = t(np.stack([f.origin for f in robot.frames]))
        self.parent = [f.parent for f in robot.frames]
        self.joint = [f.joint for f in robot.frames]
        self.link, self.center, self.radius = t(s.link, torch.long), t(s.center), t(s.radius)
        self.pairs = t(s.self_pairs, torch.long)
        self.box = t(p.kind == BOX, torch.bool)
        self.pc, self.rot, self.half = t(p.center), t(p.rot), t(p.half)

    def __call__(self, Q: np.ndarray, activation=0.02, self_activation=0.005, self_weight=1.0):
        torch = self.torch
        Qt = torch.tensor(Q, dtype=torch.float64, requires_grad=True)
        q = torch.cat([Qt, 0.5 * (Qt[:, 1:] + Qt[:, :-1])], 1).reshape(-1, 7)
        c, s = torch.cos(q), torch.sin(q)
        frames = []
        for i, o in enumerate(self.origin):
            local = o.expand(len(q), 4, 4)
            j = self.joint[i]
            if j >= 0:
                col0 = o[:, 0] * c[:, j, None] + o[:, 1] * s[:, j, None]
                col1 = -o[:, 0] * s[:, j, None] + o[:, 1] * c[:, j, None]
                local = torch.stack([col0, col1, o[:, 2].expand_as(col0), o[:, 3].expand_as(col0)], -1)
            frames.append(local if self.parent[i] < 0 else frames[self.parent[i]] @ local)
        T = torch.stack(frames, 1)[:, self.link]  # (N, M, 4, 4)
        x = (T[..., :3, :3] @ self.center[:, :, None])[..., 0] + T[..., :3, 3]  # (N, M, 3)
        loc = ((x[:, :, None, :] - self.pc)[..., None, :] @ self.rot)[..., 0, :]  # R^T (x - c): (N, M, K, 3)
        qa = loc.abs() - self.half
        box = qa.clamp(min=0).norm(dim=-1) + qa.max(-1).values.clamp(max=0)
        rho = loc[..., :2].norm(dim=-1)
        a, b = rho - self.half[:, 0], loc[..., 2].abs() - self.half[:, 1]
        cyl = torch.stack([a.clamp(min=0), b.clamp(min=0)], -1).norm(dim=-1) + torch.maximum(a, b).clamp(max=0)
        d = torch.where(self.box, box, cyl).min(-1).values - self.radius
        va, vb = x[:, self.pairs[:, 0]], x[:, self.pairs[:, 1]]
        ds = (va - vb).norm(dim=-1) - self.radius[self.pairs[:, 0]] - self.radius[self.pairs[:, 1]]
        cost = _hinge(torch, activation - d, activation).sum(-1) + \
            self_weight * _hinge(torch, self_activation - ds, self_activation).sum(-1)
        per = cost.reshape(len(Q), -1).sum(1)
        per.sum().backward()
        return per.detach().numpy(), Qt.grad.numpy()


def _hinge(torch, p, eta):
    p = p.clamp(min=0)
    return torch.where(p < eta, p * p / (2 * eta), p - 0.5 * eta)


@bench("sphere_cost_grad_12x32")
def sphere_cost_grad_12x32():
    """The fused cost + gradient of 12 random 32-waypoint trajectories (756 configurations with the
    midpoints) in float64, the planning default, beside the same kernel in float32 and a torch-autograd
    version of the cost (float64) in the same run; aim 1 ms."""
    import torch

    torch.set_num_threads(1)
    robot = default_robot()
    rng = np.random.default_rng(0)
    scene = bench_scene(rng)
    checker, checker32 = PlanningChecker(scene), PlanningChecker(scene, cost_dtype=np.float32)
    Q = rng.uniform(robot.limits.lower, robot.limits.upper, (12, 32, 7))
    ref = TorchCost(checker)
    cost_t, grad_t = ref(Q)
    cost, grad = checker.trajectory_cost(Q)
    if not (np.allclose(cost, cost_t, rtol=1e-6, atol=1e-9) and np.allclose(grad, grad_t, rtol=1e-5, atol=1e-6)):
        raise AssertionError("numba (float64) and torch costs disagree")
    cost, grad = checker32.trajectory_cost(Q)
    if not (np.allclose(cost, cost_t, rtol=1e-5) and np.allclose(grad, grad_t, rtol=1e-4, atol=1e-4)):
        raise AssertionError("numba (float32) and torch costs disagree")
    n = 50
    med, ts = median_time(lambda: checker.trajectory_cost(Q), n=n)
    med32, ts32 = median_time(lambda: checker32.trajectory_cost(Q), n=n)
    base, _ = median_time(lambda: ref(Q), n=10)
    return {"median_s": med, "p98_s": float(np.percentile(ts, 98)), "n": n, "aim_s": 0.001,
            "float32_s": med32, "float32_p98_s": float(np.percentile(ts32, 98)), "float32_ratio": med32 / med,
            "baseline": "torch_autograd_cpu_f64", "baseline_s": base, "ratio": base / med,
            "cpu_s": cpu_time(lambda: checker.trajectory_cost(Q), n),
            "float32_cpu_s": cpu_time(lambda: checker32.trajectory_cost(Q), n), "configs": 12 * 63,
            "primitives": 15, "spheres": len(checker.spheres.radius)}


def cpu_time(fn, n: int) -> float:
    """Mean process CPU time [s] of ``fn()``: on a shared machine wall time also counts waiting."""
    t0 = time.process_time()
    for _ in range(n):
        fn()
    return (time.process_time() - t0) / n


@bench("config_valid_1000")
def config_valid_1000():
    """Random configurations in a dense scene: two-tier validity (spheres, then link hulls where they flag)
    against the spheres alone in the same run."""
    robot = default_robot()
    rng = np.random.default_rng(1)
    scene = bench_scene(rng)
    checker, spheres = PlanningChecker(scene), PlanningChecker(scene, precise=False)
    q = rng.uniform(robot.limits.lower, robot.limits.upper, (1000, 7))
    med, _ = median_time(lambda: checker.config_valid(q), n=10)
    base, _ = median_time(lambda: spheres.config_valid(q), n=30)
    return {"median_s": med, "n": 10, "cpu_s": cpu_time(lambda: checker.config_valid(q), 10), "configs": 1000,
            "configs_per_s": 1000 / med, "valid_fraction": float(checker.config_valid(q).mean()),
            "spheres_only_s": base, "spheres_valid_fraction": float(spheres.config_valid(q).mean()),
            "ratio_to_spheres_only": med / base}


@bench("observed_config_valid_1000")
def observed_config_valid_1000():
    """Random configurations against one 256² depth view of the dense scene: validity against the view's
    patches (spheres against the patches' balls, then link hulls against the patches) vs the same view's
    ESDF alone (spheres against it, then hull points: the depth tier before the patches), same run."""
    from datagen.world.types import View
    from render.cameras import backproject, intrinsics, look_at
    from render.depth import DepthRenderer
    from render.esdf import ESDF

    robot = default_robot()
    rng = np.random.default_rng(1)
    scene = bench_scene(rng)
    K, T = intrinsics(256), look_at(np.array([-0.2, 0.3, 1.2]), np.array([0.6, 0.0, 0.3]))
    with DepthRenderer(256) as r:
        view = View(r.render(scene, K, T), K, T)
    patches = PlanningChecker(ESDF.from_views([view]), robot)
    voxels = PlanningChecker(ESDF.from_points(backproject(view.depth, K, T)), robot)
    q = rng.uniform(robot.limits.lower, robot.limits.upper, (1000, 7))
    med, _ = median_time(lambda: patches.config_valid(q), n=10)
    base, _ = median_time(lambda: voxels.config_valid(q), n=10)
    return {"median_s": med, "n": 10, "cpu_s": cpu_time(lambda: patches.config_valid(q), 10), "configs": 1000,
            "valid_fraction": float(patches.config_valid(q).mean()), "baseline": "ESDF with hull points",
            "baseline_s": base, "baseline_valid_fraction": float(voxels.config_valid(q).mean()),
            "ratio_to_baseline": med / base}
