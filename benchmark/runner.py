"""The runner: planners in worker processes, the clock, timeouts, isolation, resumable results.

Each worker process builds the planner once, answers one untimed warm-up query, then plans queries
sent over a pipe and times ``plan`` itself. A worker that raises reports the exception; one that
dies (native crash) or passes its deadline is killed and replaced — that problem is recorded as a
failure and the run goes on. Plans are scored in the parent, against ground truth, by
:class:`benchmark.recording.Recorder`.
"""

from __future__ import annotations

import multiprocessing as mp
import signal
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from multiprocessing.connection import wait

import numpy as np

from benchmark.cases import Case, problem_ids
from benchmark.protocol import PlanError, Query, as_plan
from benchmark.recording import Outcome, Recorder, RunSpec, listing_changes, store_listing
from benchmark.results import FAILURES, ResultsDB

GRACE_S = 1.0  # beyond the timeout, for pickling and the pipe, before a worker is killed
START_TIMEOUT_S = 300.0  # building a planner may load a model
# The largest answer the runner reads from a worker [bytes]: a plan of MAX_WAYPOINTS float64 waypoints
# is 560 kB; a worker sending more (a plugin that bypassed as_plan) is killed, its problem ``too_long``,
# before the parent holds it.
MAX_MESSAGE_BYTES = 16 << 20


# The least ``memory_limit`` a worker is given [bytes]: Python, numpy, pybullet and the robot model take
# about 0.3 GiB of data segment before a planner allocates anything; below this a worker cannot start.
MIN_MEMORY_LIMIT = 0.5 * 2**30


def worker_memory_limit(memory_limit: float | None) -> int | None:
    """The data-segment cap [bytes] a worker sets for ``memory_limit`` [bytes]: None for none, and for a
    limit at or above what ``setrlimit`` takes (the process's hard limit, or 2^63 - 1 where unlimited) —
    such a limit limits nothing. A limit below :data:`MIN_MEMORY_LIMIT` is a ValueError."""
    import resource

    if memory_limit is None:
        return None
    if not memory_limit >= MIN_MEMORY_LIMIT:  # NaN too
        raise ValueError(f"memory limit {memory_limit / 2**30:.4g} GiB is below the "
                         f"{MIN_MEMORY_LIMIT / 2**30:g} GiB a worker needs to start")
    hard = resource.getrlimit(resource.RLIMIT_DATA)[1]
    top = 2**63 - 1 if hard == resource.RLIM_INFINITY else hard
    return None if memory_limit >= top else int(memory_limit)


class _Oversized(Exception):
    """A worker's answer past MAX_MESSAGE_BYTES."""


def _receive(conn):
    """One message from a worker, read only when it is at most MAX_MESSAGE_BYTES (else _Oversized)."""
    from multiprocessing.reduction import ForkingPickler

    try:
        data = conn.recv_bytes(MAX_MESSAGE_BYTES)
    except OSError as e:
        if "bad message length" in str(e):
            raise _Oversized() from None
        raise
    return ForkingPickler.loads(data)


class RunError(RuntimeError):
    """The run itself cannot go on (the planner cannot be built, bad settings)."""


def problem_seed(seed: int, problem: int) -> int:
    """The per-problem seed handed to planners (independent of order and workers)."""
    return int(np.random.SeedSequence([seed, problem]).generate_state(1)[0])


def choose_views(n_views: int, k: int, seed: int, problem: int) -> list[int]:
    """Deterministic choice of ``k`` of a problem's ``n_views`` views (all when fewer)."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, problem, 1]))
    return sorted(rng.permutation(n_views)[:k].tolist())


def make_query(case: Case, spec: RunSpec) -> tuple[Query, list[int]]:
    """The query for ``case`` (robot left out: each worker fills in its own) and the view indices used."""
    chosen = choose_views(len(case.views), spec.views, spec.seed, case.index)
    p = case.problem
    query = Query(problem=case.index, start_q=np.asarray(p.start_q, float), goal_pose=np.asarray(p.goal_pose, float),
                  robot=None, views=tuple(case.views[i] for i in chosen),
                  scene=case.scene if spec.observation == "mesh" else None,
                  seed=problem_seed(spec.seed, case.index), timeout=spec.timeout)
    return query, chosen


def _worker_main(conn, planner: str, args: dict, memory_limit: float | None = None) -> None:
    """Worker process: build the planner, then answer queries until told to stop (None).

    ``memory_limit`` [bytes]: the worker's data segment is capped there (``RLIMIT_DATA``: heap and private
    mappings), so a planner that allocates past it gets a MemoryError, recorded as ``memory``."""
    # The parent handles Ctrl-C; a worker must not die of it mid-query.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # A process group of its own: whatever a plugin forks is in it, and ends with the worker (_Worker.kill).
    import os

    os.setpgrp()
    if memory_limit is not None:  # already clamped by worker_memory_limit
        import resource

        resource.setrlimit(resource.RLIMIT_DATA, (int(memory_limit), int(memory_limit)))
    try:
        from benchmark.registry import make_planner
        from datagen.robot.model import default_robot

        robot = default_robot()
        obj = make_planner(planner, args)
    except MemoryError as e:
        limit = f" under the memory limit of {memory_limit / 2**30:.3g} GiB" if memory_limit else ""
        conn.send(("init_error", f"MemoryError{limit}: {e}"[:500]))
        return
    except Exception as e:
        conn.send(("init_error", f"{type(e).__name__}: {e}"[:2000]))
        return
    conn.send(("ready",))
    while True:
        try:
            query = conn.recv()
        except EOFError:  # the runner is gone
            return
        if query is None:
            return
        query = replace(query, robot=robot)
        t0 = time.perf_counter()
        try:
            out = obj.plan(query)
        except PlanError as e:  # a planner that cannot take this query says why, as a failure code
            conn.send(Outcome(None, e.reason, str(e), time.perf_counter() - t0))
            continue
        except MemoryError as e:
            conn.send(Outcome(None, "memory", f"MemoryError past the worker's memory limit: {e}"[:500],
                              time.perf_counter() - t0))
            continue
        except Exception as e:
            conn.send(Outcome(None, "exception", f"{type(e).__name__}: {e}"[:500], time.perf_counter() - t0))
            continue
        wall = time.perf_counter() - t0
        try:
            plan = as_plan(out, wall)
        except PlanError as e:
            conn.send(Outcome(None, e.reason, str(e), wall))
            continue
        conn.send(Outcome(plan, "" if plan is not None else "no_solution", "", wall))


def _exit_detail(code: int | None) -> str:
    if code is not None and code < 0:
        try:
            return f"worker killed by {signal.Signals(-code).name}"
        except ValueError:
            pass
    return f"worker exited with code {code}"


class _Worker:
    """One worker process and what it is doing: 'starting', 'warming', 'idle' or 'busy' (with a case)."""

    def __init__(self, ctx, planner: str, args: dict, warm_query: Query | None, memory_limit: float | None = None):
        self.ctx, self.planner, self.args, self.memory_limit = ctx, planner, args, memory_limit
        self.warm_query = warm_query
        self.spawn()

    def spawn(self) -> None:
        parent, child = self.ctx.Pipe()
        self.conn = parent
        # not a daemon: planners may start processes of their own (BIT* runs in a child); stop() ends it
        self.proc = self.ctx.Process(target=_worker_main, args=(child, self.planner, self.args, self.memory_limit))
        self.proc.start()
        child.close()
        self.state, self.case, self.views = "starting", None, None
        self.deadline = time.monotonic() + START_TIMEOUT_S

    def send(self, query: Query, state: str, timeout: float) -> None:
        self.conn.send(query)
        self.state = state
        self.sent_at = time.monotonic()
        self.deadline = self.sent_at + timeout + GRACE_S

    def restart(self, warm: bool) -> None:
        self.kill()
        if not warm:
            self.warm_query = None
        self.spawn()

    def kill(self) -> None:
        """End the worker and every process of its group (what a plugin forked), then close the pipe."""
        import os

        if self.proc.is_alive():
            self.proc.kill()
        self.proc.join(5)
        if self.proc.pid is not None:
            try:  # the group outlives its leader while a member lives
                os.killpg(self.proc.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
        self.conn.close()

    def stop(self) -> None:
        try:
            if self.state == "idle":
                self.conn.send(None)
                self.proc.join(5)
        except (BrokenPipeError, OSError):
            pass
        self.kill()


@dataclass
class RunSummary:
    experiment_id: int
    total: int
    skipped: int
    done: int
    success: int
    failures: dict[str, int]
    dataset_changed: str = ""  # what of the dataset's files changed during the run ('' for nothing)


def run(spec: RunSpec, cases: Sequence[Case], out: str, workers: int = 1, limit: int | None = None,
        on_result: Callable[[dict], None] | None = None, overwrite: bool = False,
        start_method: str = "forkserver", memory_limit: float | None = None) -> RunSummary:
    """Plan and score ``cases[:limit]`` with ``workers`` processes; append rows to ``out``'s database.

    ``memory_limit`` [bytes] caps each worker's data segment (None: no cap); like ``workers`` it is how
    the run goes, not part of the spec. Problems already recorded for the same spec are skipped, so
    rerunning resumes — unless
    ``overwrite``, which first drops the spec's earlier rows. Cases are loaded one at a time, as
    they are dispatched. A run that records nothing (its planner cannot be built) leaves no
    experiment behind, nor a results file it would have created.
    """
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    try:
        memory_limit = worker_memory_limit(memory_limit)
    except ValueError as e:
        raise RunError(str(e)) from None
    ids = problem_ids(cases)[:limit]
    t_start = time.perf_counter()
    with ResultsDB(out) as db:
        try:
            record = Recorder(db, spec, on_result)
        except ValueError as e:  # the folder's experiment was run on another dataset
            raise RunError(str(e)) from None
        if overwrite:
            record.drop()
        done = record.recorded()
        todo = [i for i, j in enumerate(ids) if int(j) not in done]
        before = store_listing(spec.dataset) if todo else None
        changed = ""
        try:
            if todo:
                ctx = mp.get_context(start_method)
                if start_method == "forkserver":  # workers (and their replacements) fork with these imported
                    ctx.set_forkserver_preload(["benchmark.runner", "datagen.robot.model"])
                _drive(spec, cases, todo, workers, record, ctx, memory_limit)
        finally:  # an interrupted run keeps its session too
            if todo:
                changed = listing_changes(before, store_listing(spec.dataset))
            record.finish(time.perf_counter() - t_start, limit, changed)
    return RunSummary(record.experiment_id, len(ids), len(ids) - len(todo), record.done, record.success,
                      record.failures, changed)


def _drive(spec: RunSpec, cases: Sequence[Case], todo: list[int], n_workers: int, record, ctx,
           memory_limit: float | None) -> None:
    """Dispatch ``cases[i] for i in todo`` over worker processes until every one is recorded."""

    def plannable():
        for i in todo:
            case = cases[i]
            if spec.observation == "depth" and len(case.views) == 0:
                record(case, [], Outcome(None, "no_view", "no view of this problem shows its goal", 0.0))
            else:
                yield case

    queue = plannable()
    nxt = next(queue, None)
    if nxt is None:
        return
    warm_query = make_query(nxt, spec)[0]
    pool = [_Worker(ctx, spec.planner, spec.planner_args, warm_query, memory_limit)
            for _ in range(min(n_workers, len(todo)))]
    try:
        while nxt is not None or any(w.state == "busy" for w in pool):
            for w in pool:
                if w.state == "idle" and nxt is not None:
                    query, w.views = make_query(nxt, spec)
                    w.case = nxt
                    w.send(query, "busy", spec.timeout)
                    nxt = next(queue, None)
            live = [w for w in pool if w.state != "idle"]
            if not live:
                break
            timeout = max(0.0, min(w.deadline for w in live) - time.monotonic())
            ready = wait([w.conn for w in live] + [w.proc.sentinel for w in live], timeout)
            now = time.monotonic()
            for w in live:
                if w.conn in ready:
                    try:
                        msg = _receive(w.conn)
                    except _Oversized:
                        _on_oversized(w, spec, record)
                        continue
                    except (EOFError, OSError):
                        msg = None
                    if msg is not None:
                        _on_message(w, msg, spec, record)
                        continue
                if w.conn in ready or w.proc.sentinel in ready or now >= w.deadline:
                    _on_lost(w, now >= w.deadline and w.proc.is_alive(), spec, record)
    finally:
        for w in pool:
            w.stop()


def _on_message(w: _Worker, msg, spec: RunSpec, record) -> None:
    if w.state == "starting":
        if msg[0] == "init_error":
            raise RunError(f"cannot build planner {spec.planner!r}: {msg[1]}")
        if w.warm_query is not None:
            w.send(w.warm_query, "warming", spec.timeout)
        else:
            w.state = "idle"
    elif w.state == "warming":
        w.state = "idle"
    elif w.state == "busy":
        msg = _checked(msg)
        if msg.plan is not None and msg.wall > spec.timeout:
            msg = Outcome(None, "timeout", f"returned after {msg.wall:.3f} s, over the {spec.timeout} s budget",
                          msg.wall)
        case, views = w.case, w.views
        w.state, w.case = "idle", None
        record(case, views, msg)


def _checked(msg) -> Outcome:
    """A worker's answer as the parent trusts it: an Outcome whose plan passes :func:`as_plan` again (a
    plugin runs in the worker and may have replaced the worker's own check), its size first."""
    if not isinstance(msg, Outcome) or not isinstance(msg.wall, float) or not isinstance(msg.detail, str) \
            or msg.failure not in FAILURES:
        return Outcome(None, "exception", f"the worker sent {type(msg).__name__}, not an outcome", 0.0)
    if msg.plan is None:
        return msg
    try:
        return Outcome(as_plan(msg.plan, msg.wall), msg.failure, msg.detail, msg.wall)
    except PlanError as e:
        return Outcome(None, e.reason, str(e), msg.wall)


def _on_oversized(w: _Worker, spec: RunSpec, record) -> None:
    """A worker's answer too large to read: its problem fails as ``too_long`` (or the warm-up is not
    retried), and the worker, still writing, is replaced."""
    if w.state == "starting":
        raise RunError(f"planner {spec.planner!r}: its worker sent more than {MAX_MESSAGE_BYTES} bytes on start")
    if w.state == "busy":
        record(w.case, w.views, Outcome(None, "too_long", f"the worker's answer is over {MAX_MESSAGE_BYTES >> 20} "
                                        "MiB, more than a plan of the most waypoints allowed; worker killed",
                                        time.monotonic() - w.sent_at))
    w.restart(warm=w.state == "busy")


def _on_lost(w: _Worker, hung: bool, spec: RunSpec, record) -> None:
    """A worker died or passed its deadline: record its case, start a fresh one."""
    if not hung:
        w.proc.join(5)
    if w.state == "starting":
        why = f"no answer in {START_TIMEOUT_S:.0f} s" if hung else _exit_detail(w.proc.exitcode)
        raise RunError(f"planner {spec.planner!r}: its worker failed to start ({why})")
    if w.state == "busy":
        if hung:
            outcome = Outcome(None, "timeout", f"no answer within {spec.timeout} s; worker killed", spec.timeout)
        else:
            outcome = Outcome(None, "crash", _exit_detail(w.proc.exitcode), time.monotonic() - w.sent_at)
        record(w.case, w.views, outcome)
        w.restart(warm=True)
    else:  # a failed warm-up is not retried
        w.restart(warm=False)
