"""A batch in which a site fails: the failure is reported, the other sites published, exit code 2."""
import csv
import json
import pickle

import pytest

from pipeline import cli
from pipeline.commands import batch_tasks as batch
from pipeline.errors import InputError, SolutionError


def test_errors_survive_pickling():
    # a Dask worker's error reaches the client pickled; rebuilt from its parts it reads the same
    for e in (InputError("a/site.toml", "bad value; expected a number", 12), SolutionError("x", "diverged")):
        back = pickle.loads(pickle.dumps(e))
        assert type(back) is type(e) and str(back) == str(e) and back.line == e.line


@pytest.fixture()
def threads_cluster():
    # workers as threads of this process, so a patched module function is the one they run
    from distributed import LocalCluster
    with LocalCluster(n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None) as c:
        yield c.scheduler_address


def test_a_failing_site_fails_alone(threads_cluster, tmp_path, monkeypatch, capsys):
    real = batch.run_site

    def run_site(site, *args, **kw):
        if site == "IP-8.1":
            raise SolutionError(f"{site}/input", "the attitude did not converge (planted)")
        return real(site, *args, **kw)

    monkeypatch.setattr(batch, "run_site", run_site)
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as ex:
        cli.main(["-q", "batch", "IP-1", "IP-8.1", "--scheduler", threads_cluster, "--out", str(out),
                  "--exact-times", "--no-charts"])
    assert ex.value.code == 2
    err = capsys.readouterr()
    assert "1 of 2 sites failed (IP-8.1)" in err.err
    assert "IP-8.1   FAILED: SolutionError" in err.out
    rows = list(csv.DictReader(open(out / "batch_failures.csv")))
    assert [(r["site"], r["error_type"]) for r in rows] == [("IP-8.1", "SolutionError")]
    assert "planted" in rows[0]["error"]
    # the good site is published whole, the failed one not at all, the figure over the good one
    assert (out / "IP-1" / "attitude.json").exists()
    assert not (out / "IP-8.1").exists()
    doc = json.loads((out / "figure.json").read_text())
    feats = list(csv.DictReader(open(out / "features.csv")))
    assert doc["n_features"] == len(feats) > 100 and {r["site"] for r in feats} == {"IP-1"}
    # a later batch with no failure removes the stale list
    monkeypatch.setattr(batch, "run_site", real)
    cli.main(["-q", "batch", "IP-1", "--scheduler", threads_cluster, "--out", str(out), "--exact-times",
              "--no-charts"])
    assert not (out / "batch_failures.csv").exists()


def _free_port():
    import socket
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("address, says", [
    ("tcp://127.0.0.1:{port}", "no Dask scheduler listens there"),      # refused: at once, not after a timeout
    ("nonsense::", "not a scheduler address"),
])
def test_unusable_scheduler_address_is_named(tmp_path, capsys, address, says):
    address = address.format(port=_free_port())
    with pytest.raises(SystemExit) as e:
        cli.main(["-q", "batch", "IP-1", "--scheduler", address, "--out", str(tmp_path / "b")])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert address in err and says in err and "Traceback" not in err
    assert not (tmp_path / "b").exists()


def test_a_service_that_is_not_dask_is_named(tmp_path, capsys):
    """A port that answers with other bytes (here an HTTP-like reply read by Dask as a frame length)."""
    import socket
    import threading
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen()

    def serve():
        while True:
            try:
                c, _ = srv.accept()
            except OSError:
                return
            c.sendall(b"HTTP/1.0 400 Bad Request\r\n\r\n" * 4)
            c.close()

    threading.Thread(target=serve, daemon=True).start()
    address = f"tcp://127.0.0.1:{srv.getsockname()[1]}"
    try:
        with pytest.raises(InputError) as e:
            batch.run_batch(["IP-1"], tmp_path / "b", scheduler=address, timeout_s=5.0, progress=False)
    finally:
        srv.close()
    assert address in str(e.value)
    assert not (tmp_path / "b").exists()


def test_a_silent_service_is_named_not_waited_on(tmp_path, capsys):
    """A port that accepts and says nothing (an HTTP server waits for a request): Dask's client would
    wait forever; the address is refused after the probe's timeout, before any output is made."""
    import socket
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen()
    address = f"tcp://127.0.0.1:{srv.getsockname()[1]}"
    try:
        with pytest.raises(SystemExit) as e:
            cli.main(["-q", "batch", "IP-1", "--scheduler", address, "--out", str(tmp_path / "b")])
    finally:
        srv.close()
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert address in err and "not a Dask scheduler" in err
    assert not (tmp_path / "b").exists()
