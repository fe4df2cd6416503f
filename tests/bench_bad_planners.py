"""Planners for the runner tests, loaded by file path (``tests/bench_bad_planners.py:NAME``).

``straight`` goes in a joint-space line to a goal configuration given per problem. ``misbehave``
does that for some problems and fails in one particular way on each of the others.
"""

import ctypes
import multiprocessing
import os
import time

import numpy as np

from benchmark.protocol import Plan, PlanError


class Straight:
    def __init__(self, goals: dict, dt: float = 0.1, n: int = 32):
        self.goals, self.dt, self.n = {int(k): np.asarray(v, float) for k, v in goals.items()}, dt, n

    def line(self, query):
        return np.linspace(query.start_q, self.goals[query.problem], self.n)

    def plan(self, query):
        return Plan(self.line(query), self.dt, {"perception": 0.0})


class Misbehave(Straight):
    """Behaviour by problem index: see BEHAVIOUR."""

    def plan(self, query):
        what = BEHAVIOUR.get(query.problem, "ok")
        q = self.line(query)
        if what == "raises":
            raise RuntimeError("planner bug")
        if what == "declines":  # a planner that cannot take this query, saying why
            raise PlanError("no_view", "needs a depth view")
        if what == "hangs":
            time.sleep(3600)
        if what == "aborts":
            os.abort()
        if what == "segfaults":
            ctypes.string_at(0)
        if what == "nan":
            q[5, 2] = np.nan
            return q, self.dt
        if what == "wrong_shape":
            return q[:, :6], self.dt
        if what == "bad_dt":
            return q, -0.1
        if what == "none":
            return None
        if what == "out_of_limits":
            q[10:20, 0] = 3.5  # beyond joint 1's 2.8973 rad
            return q, self.dt
        if what == "too_fast":
            return q, 1e-3
        if what == "child_process":  # as BIT* does: a planner may start processes of its own
            child = multiprocessing.get_context("fork").Process(target=time.sleep, args=(0.0,))
            child.start()
            child.join()
        return q, self.dt


BEHAVIOUR = {1: "raises", 2: "hangs", 3: "aborts", 4: "segfaults", 5: "nan", 6: "wrong_shape", 7: "bad_dt",
             8: "none", 9: "out_of_limits", 10: "too_fast", 11: "child_process",
             12: "declines"}


def straight(**args):
    """Straight line to a given goal configuration."""
    return Straight(**args)


def misbehave(**args):
    """Fails on purpose, one way per problem."""
    return Misbehave(**args)


def broken(**args):
    """Cannot even be built."""
    raise ValueError("missing model file")


class Greedy(Straight):
    """Problem 0 asks for 4 GiB at once; the others plan a straight line."""

    def plan(self, query):
        if query.problem == 0:
            np.ones(2**29)  # 4 GiB of float64
        return super().plan(query)


def greedy(goals: dict):
    return Greedy(goals)
