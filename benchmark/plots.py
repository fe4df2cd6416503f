"""The report's figures: success within a plan-time budget and plan-time quantiles, a panel per
(dataset, split, observation), and failed plans drawn with what they hit.

Every planner keeps one colour (and name) in every panel and figure; one legend per figure, under its
panels; fonts are sized for a page (ticks 10 pt, titles 11 pt).
"""

from __future__ import annotations

import os
import textwrap

import numpy as np

from benchmark.columns import Column, group_title, groups, summary

FONT = {"font.size": 10, "axes.titlesize": 11, "axes.labelsize": 10, "legend.fontsize": 10}
# plan-time bars: (summary key, legend name, alpha, hatch) — told apart by shade and pattern both
QUANTILES = (("time", "mean", 1.0, ""), ("time_p75", "p75", 0.55, "//"), ("time_p98", "p98", 0.25, "xx"))
OBSTACLE, HIT, ARM, PATH, GOAL = "#9a9a9a", "#d62728", "#ff7f0e", "#1f77b4", "#2ca02c"


def planner_colours(cols: list[Column]) -> dict[str, tuple]:
    """A fixed colour per planner configuration (by first appearance), the same in every plot and panel."""
    import matplotlib.pyplot as plt

    names = list(dict.fromkeys(c.planner for c in cols))
    cmap = plt.get_cmap("tab10" if len(names) <= 10 else "tab20")
    return {n: cmap(i % cmap.N) for i, n in enumerate(names)}


def _facets(cols: list[Column], width: float, height: float):
    """A figure with a panel per group — a row per (dataset, split), a column per observation — and the
    groups by panel; panels with no group are hidden."""
    import matplotlib.pyplot as plt

    by = groups(cols)
    rows = list(dict.fromkeys(k[:2] for k in by))
    obs = sorted({k[2] for k in by})
    fig, axes = plt.subplots(len(rows), len(obs), figsize=(width * len(obs), height * len(rows)), squeeze=False,
                             layout="constrained")
    panels = []
    for i, r in enumerate(rows):
        for j, o in enumerate(obs):
            key = (*r, o)
            if key in by:
                panels.append((axes[i, j], key, by[key]))
            else:
                axes[i, j].set_visible(False)
    return fig, panels


def _log_seconds(ax, axis: str, lo: float, hi: float) -> None:
    """A log time axis from ``lo`` to ``hi`` [s], ticks labelled as plain numbers (0.01, 0.1, 1) — and at 2
    and 5 too where it spans under two decades, so it always shows several labels."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    a = ax.xaxis if axis == "x" else ax.yaxis
    (ax.set_xscale if axis == "x" else ax.set_yscale)("log")
    (ax.set_xlim if axis == "x" else ax.set_ylim)(lo, hi)
    a.set_major_locator(LogLocator(base=10, subs=(1.0, 2.0, 5.0) if hi / lo < 100 else (1.0,)))
    a.set_major_formatter(FuncFormatter(lambda x, _: f"{x:g}"))
    a.set_minor_formatter(NullFormatter())


def _span(values: np.ndarray) -> tuple[float, float]:
    """A log axis range [s] around the positive finite ``values`` (a decade when there are none)."""
    v = values[np.isfinite(values) & (values > 0)]
    lo, hi = (v.min() / 2, v.max() * 2) if len(v) else (1e-3, 1.0)
    return lo, max(hi, lo * 10)


def plot_success_vs_budget(cols: list[Column], path: str) -> None:
    """Share of all problems solved successfully within a plan-time budget, a panel per group."""
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    colours = planner_colours(cols)
    with plt.rc_context(FONT):
        fig, panels = _facets(cols, 5.2, 3.9)
        times = np.concatenate([c.runs["time"][c.runs["success"].astype(bool)] for c in cols])
        lo, hi = _span(times)
        budgets = np.geomspace(lo, hi, 200)
        for ax, key, group in panels:
            for c in group:
                ok = c.runs["success"].astype(bool)
                t = np.sort(c.runs["time"][ok & np.isfinite(c.runs["time"])])
                n = max(1, len(c.runs["problem"]))
                ax.plot(budgets, 100.0 * np.searchsorted(t, budgets, side="right") / n, color=colours[c.planner],
                        lw=2)
            _log_seconds(ax, "x", lo, hi)
            ax.set(title=group_title(key), xlabel="plan-time budget [s]", ylabel="solved within it [% of problems]",
                   ylim=(0, 100))
            ax.grid(alpha=0.3)
        fig.legend([Line2D([], [], color=colours[p], lw=2) for p in colours], list(colours), loc="outside lower center",
                   ncols=min(len(colours), 5), frameon=False)
        fig.savefig(path, dpi=110)
        plt.close(fig)


def plot_plan_time(cols: list[Column], path: str) -> None:
    """Plan-time mean / p75 / p98 over successful problems per planner (the paper's Fig. 2), a panel per
    group: horizontal bars in the planner's colour, the quantiles told apart by shade and hatch. A planner
    with no bar says why: no successes, or successes without recorded plan times (a scored file)."""
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    colours = planner_colours(cols)
    tallest = max(len(g) for g in groups(cols).values())
    with plt.rc_context(FONT):
        fig, panels = _facets(cols, 5.6, 1.3 + 0.55 * tallest)
        sums = {id(c): summary(c.runs) for c in cols}
        lo, hi = _span(np.array([sums[id(c)][k] for c in cols for k, *_ in QUANTILES]))
        width = 0.8 / len(QUANTILES)
        for ax, key, group in panels:
            y = np.arange(len(group))[::-1]  # first planner on top
            values = np.array([[sums[id(c)][k] for k, *_ in QUANTILES] for c in group])
            _log_seconds(ax, "x", lo, hi)
            for k, (_, _, alpha, hatch) in enumerate(QUANTILES):
                ok = np.isfinite(values[:, k]) & (values[:, k] > 0)
                ax.barh(y[ok] + (1 - k) * width, values[ok, k], width, hatch=hatch, alpha=alpha,
                        color=[colours[c.planner] for c, o in zip(group, ok) if o], edgecolor="0.2", linewidth=0.6)
            for yi, c, v in zip(y, group, values):
                s = sums[id(c)]
                if not np.isfinite(v).any():
                    why = "0 successes" if not s["successes"] else \
                        f"no plan times recorded ({s['successes']}/{s['problems']} successes)"
                    ax.text(lo * 1.2, yi, why, va="center", color="0.2")
            ax.set_yticks(y, [c.planner for c in group])
            ax.set_ylim(-0.6, len(group) - 0.4)
            ax.set(title=group_title(key), xlabel="plan time [s], successful problems")
            ax.grid(axis="x", which="major", alpha=0.3)
        fig.legend([Patch(facecolor="0.35", alpha=a, edgecolor="0.2", hatch=h) for _, _, a, h in QUANTILES],
                   [n for _, n, _, _ in QUANTILES], loc="outside lower center", ncols=len(QUANTILES), frameon=False,
                   handlelength=3, handleheight=1.5)
        fig.savefig(path, dpi=110)
        plt.close(fig)


def pick_failures(cols: list[Column], n: int = 9) -> list[tuple[Column, int]]:
    """Up to ``n`` (column, row) failed plans with a trajectory: one per (planner, failure code, dataset) —
    the deepest contact of its kind there, the depth observation's where both have one — taken a dataset
    at a time, collisions first, so every dataset of the report shows."""
    found: dict[tuple[str, str, str], list[tuple[Column, int]]] = {}
    for c in cols:
        r = c.runs
        for i in np.flatnonzero(r["solved"].astype(bool) & ~r["success"].astype(bool) & (r["n_waypoints"] > 0)):
            found.setdefault((c.group[0], c.planner, str(r["failure"][i])), []).append((c, int(i)))
    datasets = list(dict.fromkeys(k[0] for k in found))
    queues = [sorted((k for k in found if k[0] == d), key=lambda k: (k[2] not in ("collision", "self_collision"),
                                                                        k[1:])) for d in datasets]
    out = []
    while len(out) < n and any(queues):
        for q in queues:
            if q and len(out) < n:
                out.append(min(found[q.pop(0)], key=lambda ci: (ci[0].group[2] != "depth",
                                                                -np.nan_to_num(ci[0].runs["penetration_mm"][ci[1]]))))
    return out


def contact_point(checker, q: np.ndarray, link: str, body: str) -> np.ndarray | None:
    """Where ``link`` touches ``body`` (an obstacle or link, names as the ground truth gives them) at
    ``q (7,)``: the FCL contact position ``(3,)`` [m] in the base frame, None where they do not touch."""
    import fcl

    from datagen.collision.groundtruth import place

    geom = checker.geometry
    frames = checker.robot.fk(q)
    slot = {name: s for s, name in enumerate(geom.names)}

    def solid(name):
        if name in checker.obstacle_names:
            return checker.obstacles[checker.obstacle_names.index(name)]
        return place(checker.link_objects[slot[name]], frames[geom.links[slot[name]]])

    result = fcl.CollisionResult()
    fcl.collide(solid(link), solid(body), fcl.CollisionRequest(num_max_contacts=8, enable_contact=True), result)
    return np.mean([ct.pos for ct in result.contacts], axis=0) if result.contacts else None


def _primitive_meshes(scene) -> list[tuple[str, object]]:
    """Each primitive of ``scene`` as ``(name, trimesh)``, named as the ground truth names obstacles."""
    from datagen.world.scene import Scene

    return [(f"cuboid {k}", Scene.from_primitives(scene.kind, cuboids=[c]).meshes()) for k, c in
            enumerate(scene.cuboids())] + \
        [(f"cylinder {k}", Scene.from_primitives(scene.kind, cylinders=[c]).meshes(24)) for k, c in
         enumerate(scene.cylinders())]


def _clipped(triangles: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> list[np.ndarray]:
    """``triangles (F, 3, 3)`` cut to the box ``lo (3,)`` .. ``hi (3,)`` [m] (Sutherland–Hodgman, a plane at
    a time): polygons ``(k, 3)``, left open where cut. A 3-D panel draws what lies past its limits, so a
    large table would cover the panel."""
    out = []
    for poly in triangles:
        for axis in range(3):
            for sign, bound in ((1.0, lo[axis]), (-1.0, hi[axis])):
                inside = sign * (poly[:, axis] - bound)  # >= 0 within
                kept = []
                for k in range(len(poly)):
                    a, b, da, db = poly[k], poly[(k + 1) % len(poly)], inside[k], inside[(k + 1) % len(poly)]
                    if da >= 0:
                        kept.append(a)
                    if (da >= 0) != (db >= 0):
                        kept.append(a + (b - a) * da / (da - db))
                poly = np.array(kept).reshape(-1, 3)
        if len(poly) >= 3:
            out.append(poly)
    return out


def _contact_words(check) -> str:
    """A ground-truth check's first contact in words (for runs recorded before failure details said it)."""
    if not check.bodies:
        return "no contact along the path"
    (link, other), = check.bodies[:1]
    return f"{link} hits {other} at waypoint {check.waypoint:.1f}, {1000 * check.penetration:.1f} mm deep"


def _at(q: np.ndarray, w: float) -> np.ndarray:
    """The configuration at fractional waypoint ``w`` of ``q (T, 7)``."""
    k = int(np.clip(np.floor(w), 0, len(q) - 1))
    f = w - k if k + 1 < len(q) else 0.0
    return q[k] + f * (q[min(k + 1, len(q) - 1)] - q[k])


def plot_failures(picks: list[tuple[Column, int]], path: str, set_of) -> None:
    """Failed plans, one panel each: the scene (the obstacle hit in red), the planned hand path, the arm
    at the failing waypoint, the contact point and the goal; titled with planner, dataset, set
    (``set_of(column, row) -> name``), problem and what went wrong."""
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    from benchmark.results import decode_trajectory
    from datagen.collision.groundtruth import GroundTruthChecker
    from datagen.robot.model import default_robot
    from datagen.store.dataset import open_dataset
    from datagen.store.picture import robot_triangles

    robot = default_robot()
    datasets = {}
    ncols = min(3, len(picks))
    nrows = -(-len(picks) // ncols)
    with plt.rc_context(FONT):
        fig = plt.figure(figsize=(5.4 * ncols, 5.6 * nrows + 0.6), layout="constrained")
        for k, (col, i) in enumerate(picks):
            r = {key: v[i] for key, v in col.runs.items()}
            ds_path = col.setup.get("dataset", "")
            ds = datasets.setdefault(ds_path, open_dataset(ds_path))
            problem = ds.problem(int(r["problem"]))
            scene = ds.scene(problem.scene)
            checker = GroundTruthChecker(scene, robot)
            q = decode_trajectory(r["trajectory"], int(r["n_waypoints"])).astype(float)
            contact = checker.check_trajectory(q)  # the path's first contact, as scored (past any limit failure)
            w = contact.waypoint if contact.bodies else r["collision_waypoint"]
            at = _at(q, w) if np.isfinite(w) else q[-1]
            ax = fig.add_subplot(nrows, ncols, k + 1, projection="3d")
            hit = {b for pair in contact.bodies for b in pair}
            arm = robot_triangles(robot, at)
            ee = robot.fk(q)[:, robot.ee_index, :3, 3]
            meshes = _primitive_meshes(scene)
            point = contact_point(checker, at, *contact.bodies[0]) if contact.bodies else None
            # framed on the arm, its path and the goal (a large table hit stays cut to the frame)
            seen = np.concatenate([arm.reshape(-1, 3), ee, problem.goal_pose[None, :3]])
            lo, hi = seen.min(0), seen.max(0)
            c, h = (lo + hi) / 2, max(0.2, float((hi - lo).max()) / 2 + 0.05)
            box = (c - h, c + h)
            box[0][2] = max(-0.05, c[2] - h)
            for name, m in meshes:
                tris = _clipped(m.vertices[m.faces], *box)
                if tris:
                    ax.add_collection3d(Poly3DCollection(tris, alpha=0.5 if name in hit else 0.1,
                                                         facecolor=HIT if name in hit else OBSTACLE, edgecolor="0.5",
                                                         linewidths=0.1))
            ax.add_collection3d(Poly3DCollection(arm, alpha=0.3, facecolor=ARM, edgecolor="none"))
            ax.plot(*ee.T, color=PATH, lw=2)
            ax.scatter(*problem.goal_pose[:3], color=GOAL, s=80, marker="*", depthshade=False)
            if point is not None:
                ax.scatter(*point, color="k", s=110, marker="X", depthshade=False)
            ax.set(xlim=(box[0][0], box[1][0]), ylim=(box[0][1], box[1][1]), zlim=(box[0][2], box[1][2]),
                   xlabel="x [m]", ylabel="y [m]", zlabel="z [m]")
            ax.set_box_aspect(tuple(box[1] - box[0]))
            ax.tick_params(labelsize=8)
            ax.view_init(elev=25, azim=-140)  # from behind the robot, looking into the scene
            what = r["failure"] + ": " + (r["failure_detail"] or _contact_words(contact))
            name = os.path.basename(os.path.normpath(ds_path))
            # inside the panel's top margin: a 3-D panel's title is clipped by the layout
            ax.text2D(0.0, 1.0, f"{col.planner} [{col.group[2]}] · {name} · {set_of(col, i)} · problem "
                      f"{int(r['problem'])}\n" + "\n".join(textwrap.wrap(what, 60)[:3]), transform=ax.transAxes,
                      va="top", fontsize=10)
        handles = [Line2D([], [], color=PATH, lw=2), Line2D([], [], color=ARM, lw=8, alpha=0.4),
                   Line2D([], [], color=HIT, lw=8, alpha=0.6), Line2D([], [], color="k", marker="X", ls="", ms=9),
                   Line2D([], [], color=GOAL, marker="*", ls="", ms=12)]
        fig.legend(handles, ["planned hand path", "arm at the failure", "obstacle hit", "contact", "goal"],
                   loc="outside lower center", ncols=5, frameon=False)
        fig.savefig(path, dpi=100)
        plt.close(fig)
