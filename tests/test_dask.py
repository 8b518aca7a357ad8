"""A batch through a real Dask cluster: a `dask scheduler` and two `dask worker` processes on loopback."""
import json
import os
import re
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import SHARED

BIN = Path(sys.executable).parent


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    port = _free_port()
    addr = f"tcp://127.0.0.1:{port}"
    logs = tmp_path_factory.mktemp("dask")
    env = dict(os.environ, DASK_DISTRIBUTED__WORKER__DAEMON="False")
    procs = [subprocess.Popen([str(BIN / "dask"), "scheduler", "--host", "127.0.0.1", "--port", str(port),
                               "--no-dashboard"], stdout=open(logs / "scheduler.log", "w"),
                              stderr=subprocess.STDOUT, env=env)]
    for i in range(2):
        procs.append(subprocess.Popen([str(BIN / "dask"), "worker", addr, "--nworkers", "1", "--nthreads", "1",
                                       "--no-dashboard", "--name", f"w{i}"],
                                      stdout=open(logs / f"worker{i}.log", "w"), stderr=subprocess.STDOUT, env=env))
    from distributed import Client
    deadline = time.time() + 60
    while True:
        try:
            with Client(addr, timeout="2s") as c:
                if len(c.scheduler_info()["workers"]) == 2:
                    workers = set(c.scheduler_info()["workers"])
                    break
        except OSError:
            pass
        if time.time() > deadline:
            raise RuntimeError("the Dask cluster did not come up: " + (logs / "scheduler.log").read_text())
        time.sleep(0.5)
    yield addr, workers
    for p in procs:
        p.terminate()
    for p in procs:
        p.wait(timeout=30)


def test_batch_on_an_existing_cluster(cluster, tmp_path):
    addr, workers = cluster
    out = tmp_path / "batch"
    p = subprocess.run([str(BIN / "lunarshape"), "-q", "batch", "IP-1", "IP-8.1", "IP-7", "--scheduler", addr,
                        "--out", str(out), "--exact-times", "--no-charts"], capture_output=True, text=True,
                       timeout=600)
    assert p.returncode == 0, p.stderr
    used = set(re.findall(r"\(worker (tcp://[0-9.:]+)\)", p.stdout))
    assert used and used <= workers              # every site ran on the cluster's workers
    doc = json.loads((out / "figure.json").read_text())
    assert doc["n_features"] > 500
    assert abs(doc["mean_radius_km"] - 1736.5) < 1.5
    for s in ("IP-1", "IP-8.1", "IP-7"):
        assert (out / s / "attitude.json").exists()
        prov = json.loads((out / s / "summary.json").read_text())["provenance"]
        assert prov["site_dir"] == str((out / s / "input").resolve())      # not the staging directory
    contract = SHARED / "checks" / "contract.py"
    if contract.exists():
        c = subprocess.run([sys.executable, str(contract), str(out)], capture_output=True, text=True)
        assert c.returncode == 0, c.stdout


@pytest.mark.parametrize("n_sites", [1, 2, 3, 5])
def test_photographs_in_site_order_but_the_last_two_sites_taken_in_turn(n_sites):
    """Dask runs the higher priority first: every photograph of a site before the next site's,
    except that the last two sites alternate (their measurings then end the batch side by side);
    a site's measuring outranks every photograph."""
    from pipeline.commands.batch_tasks import _MEASURE_PRIORITY, _photo_priority
    n_photos = 4
    tasks = [(i, k) for i in range(n_sites) for k in range(n_photos)]
    order = sorted(tasks, key=lambda t: -_photo_priority(t[0], t[1], n_sites))
    head = max(n_sites - 2, 0)
    want = [(i, k) for i in range(head) for k in range(n_photos)]
    want += [(i, k) for k in range(n_photos) for i in range(head, n_sites)]
    assert order == want
    assert len({_photo_priority(i, k, n_sites) for i, k in tasks}) == len(tasks)     # no ties
    assert all(_photo_priority(i, k, n_sites) < _MEASURE_PRIORITY for i, k in tasks)
