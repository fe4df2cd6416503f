"""A real dask cluster: ``dask scheduler`` and ``dask worker --nworkers 2 --nthreads 1`` started on their own
(the CLI, in their own sessions), then ``seeder-data run --scheduler tcp://…`` builds the store a local
run builds, though one worker process is killed (SIGKILL) while it solves a batch: the nanny restarts
it, the scheduler reruns its task, and every array comes out the same (``problems/solve_time``, a
measurement, excepted). The workers are non-daemonic, so the solves run in child processes as on a
local cluster (docs/pipeline.md)."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import yaml
import zarr

from datagen.runtime.threads import one_thread_env
from datagen.store.dataset import ARRAYS, MEASURED
from pipelines.batches import batch_path

BIN = os.path.dirname(sys.executable)
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TINY = {"scenes": {"count": 4, "batch_size": 1, "kinds": ["cubby", "tabletop"]}, "problems": {"n": 1},
        "solve": {"use_graph": False, "isolate": True,
                  "expert": {"attempts": 1, "n_seeds": 4, "optimizer": {"iterations": 15}}},
        "render": {"resolution": 128},
        "pack": {"chunk_rows": 2, "shard_rows": 4, "view_chunk_rows": 1, "view_shard_rows": 2}}


def _wait(what: str, done, timeout: float = 120, procs=()):
    deadline = time.monotonic() + timeout
    while not done():
        dead = [p.args[:2] for p in procs if p.poll() is not None]
        assert not dead, f"{dead} exited while waiting for {what}"
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.05)


@pytest.fixture
def cluster(tmp_path):
    """``(address, client)`` of a scheduler and one ``dask worker`` process with two worker processes."""
    from distributed import Client

    procs = []

    def start(*args, **env):
        log = open(tmp_path / f"{args[0]}.log", "w")
        procs.append(subprocess.Popen([os.path.join(BIN, "dask"), *args], cwd=tmp_path, start_new_session=True,
                                      stdout=log, stderr=subprocess.STDOUT, env={**os.environ, **env}))

    file = tmp_path / "scheduler.json"
    start("scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard", "--scheduler-file", str(file))
    try:
        _wait("the scheduler", file.exists, procs=procs)
        address = json.loads(file.read_text())["address"]
        # non-daemonic worker processes may start the solver's children; one BLAS thread each
        start("worker", address, "--nworkers", "2", "--nthreads", "1", "--no-dashboard",
              "--local-directory", str(tmp_path / "dask"), **one_thread_env(), DASK_DISTRIBUTED__WORKER__DAEMON="False")
        with Client(address, timeout=60) as client:
            _wait("two workers", lambda: len(client.scheduler_info()["workers"]) == 2, procs=procs)
            yield address, client
    finally:
        for p in procs:  # each leads its own session: the group takes its workers and solver children along
            try:
                os.killpg(p.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            p.wait()


def _run(tmp_path, name, *extra):
    return subprocess.Popen([os.path.join(BIN, "seeder-data"), "run", "--config", str(tmp_path / "tiny.yaml"),
                             "--out", str(tmp_path / f"{name}.zarr"), "--quiet", *extra], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _files(store) -> dict[str, bytes]:
    return {os.path.relpath(os.path.join(d, f), store): open(os.path.join(d, f), "rb").read()
            for d, _, fs in os.walk(store) for f in fs}


def test_a_run_on_a_real_cluster_survives_a_killed_worker_and_builds_the_local_arrays(tmp_path, cluster):
    address, client = cluster
    (tmp_path / "tiny.yaml").write_text(yaml.safe_dump(TINY))
    run = _run(tmp_path, "remote", "--scheduler", address)
    work = str(tmp_path / "remote.work")
    solving = {}

    def a_worker_solves():
        for worker, keys in client.processing().items():
            for key in keys:
                if str(key).startswith("solve-batch-"):
                    solving.update(worker=worker, batch=int(str(key).split("-")[2]))
                    return True
        return False

    _wait("a solve task", a_worker_solves, timeout=240, procs=[run])
    pid = client.run(os.getpid, workers=[solving["worker"]])[solving["worker"]]
    in_flight = not os.path.exists(batch_path(work, "solve", solving["batch"]))
    os.kill(pid, signal.SIGKILL)
    assert in_flight  # killed before its batch was written
    local = _run(tmp_path, "local", "--scheduler", "inline")  # meanwhile, the same run in one process
    out, err = run.communicate(timeout=300)
    assert run.returncode == 0, err[-3000:]
    assert "made 4 scenes" in out
    out, err = local.communicate(timeout=300)
    assert local.returncode == 0, err[-3000:]
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)
    _wait("the nanny's restart", lambda: len(client.scheduler_info()["workers"]) == 2)
    assert solving["worker"] not in client.scheduler_info()["workers"]  # a new process took its place
    a, b = zarr.open_group(tmp_path / "local.zarr", mode="r"), zarr.open_group(tmp_path / "remote.zarr", mode="r")
    assert {k: v for k, v in a.attrs.items() if k != "cost"} == {k: v for k, v in b.attrs.items() if k != "cost"}
    for name in ARRAYS:
        if name not in MEASURED:
            np.testing.assert_array_equal(a[name][...], b[name][...], err_msg=name)
    fa, fb = _files(tmp_path / "local.zarr"), _files(tmp_path / "remote.zarr")
    assert fa.keys() == fb.keys()
    differ = {k for k in fa if fa[k] != fb[k]}  # encoded alike: every process compresses with blosc's own zstd
    assert differ <= {"zarr.json"} | {k for k in fa if k.startswith("problems/solve_time/")}, differ
