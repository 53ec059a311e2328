"""The Ray engine against a real Ray cluster of two nodes on this machine (issue 20).

The test starts the head (``ray start --head --num-cpus 1``) and a second node
(``ray start --address ... --num-cpus 1``), each as a blocking process of its own session in a
temporary directory of its own, runs tasks, a recording and an evaluation on them, and stops
both (by their process ids). It checks that tasks ran on both nodes and that every result
equals the serial one. Skipped without the ``ray`` extra (``.ci/run`` installs it).
"""

from __future__ import annotations

import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("ray")

from sfm_envs.parallel import run_tasks  # noqa: E402

pytestmark = pytest.mark.slow
RAY = str(Path(sys.executable).with_name("ray"))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _start(args: list[str], temp: str) -> subprocess.Popen:
    return subprocess.Popen([RAY, "start", "--block", "--disable-usage-stats", *args],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True, env={**os.environ, "RAY_TMPDIR": temp})


def _auth_token(temp: str) -> dict[str, str]:
    """Token authentication for the test cluster, as docs/scale-out.md sets it up: one token
    that every node and every driver reads (here Ray 2.61's `ray start --head` refused to start
    without one), in the cluster's own directory rather than ~/.ray."""
    path = Path(temp) / "auth_token"
    path.write_text(secrets.token_hex(32))
    path.chmod(0o600)
    return {"RAY_AUTH_MODE": "token", "RAY_AUTH_TOKEN_PATH": str(path)}


#: The head's client proxy waits 30 s (Ray's default) for each client's own server to come up;
#: inside a full `make test` on 2 cores it took longer twice in one run ("Starting Ray client
#: server failed", its log empty), so the test cluster gives it 120 s.
CLIENT_SERVER_WAIT = {"RAY_CLIENT_SERVER_CHECK_CHANNEL_TIMEOUT_S": "120"}


def _stop(proc: subprocess.Popen) -> None:
    """End a ``ray start --block`` and what it started (its own process group)."""
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            pass
    try:
        os.killpg(proc.pid, signal.SIGKILL)  # any process of that group left
    except ProcessLookupError:
        pass
    proc.wait()


def _nodes(ray: object, n: int, timeout: float = 180.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if sum(1 for x in ray.nodes() if x["Alive"]) >= n:
            return
        time.sleep(0.5)
    raise AssertionError(f"the Ray cluster did not reach {n} nodes in {timeout:.0f} s")


@dataclass(frozen=True)
class Cluster:
    """The test cluster: the head's GCS ``address``, its Ray Client address ``client``
    (``ray://``) and the cluster's directory ``temp`` (its token and logs)."""

    address: str
    client: str
    temp: str


@pytest.fixture(scope="module")
def cluster() -> Iterator[Cluster]:
    import ray
    from ray import cloudpickle

    cloudpickle.register_pickle_by_value(sys.modules[__name__])  # the workers cannot import it

    temp = tempfile.mkdtemp(prefix="sfm-ray-", dir="/tmp")  # short: Ray's socket paths
    env = pytest.MonkeyPatch()
    for k, v in {**_auth_token(temp), **CLIENT_SERVER_WAIT}.items():  # nodes, driver, client
        env.setenv(k, v)
    port, client_port = _free_port(), _free_port()
    address = f"127.0.0.1:{port}"
    procs = [_start(["--head", "--num-cpus", "1", "--port", str(port),
                     "--ray-client-server-port", str(client_port),
                     "--node-ip-address", "127.0.0.1", "--include-dashboard", "false",
                     "--temp-dir", temp], temp)]
    try:
        deadline = time.monotonic() + 180
        while True:  # the head's port open
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                break
            except OSError:
                assert procs[0].poll() is None, "ray start --head ended"
                assert time.monotonic() < deadline, "the Ray head did not start in 180 s"
                time.sleep(0.5)
        procs.append(_start(["--address", address, "--num-cpus", "1",
                             "--node-ip-address", "127.0.0.1"], temp))
        from sfm_envs.parallel import connect_ray

        connect_ray(address)
        _nodes(ray, 2)
        yield Cluster(address, f"ray://127.0.0.1:{client_port}", temp)
    finally:
        if ray.is_initialized():
            ray.shutdown()
        for p in reversed(procs):
            _stop(p)
        shutil.rmtree(temp, ignore_errors=True)
        env.undo()


def _square_slowly(x: int) -> int:
    time.sleep(1.0)  # long enough that both one-CPU nodes take tasks
    return x * x


def test_tasks_run_on_both_nodes(cluster: Cluster) -> None:
    where: list[str] = []
    got = run_tasks(_square_slowly, list(range(6)), ray=cluster.address, where=where)
    assert got == run_tasks(_square_slowly, list(range(6)))
    assert len(set(where)) == 2, f"the tasks ran on {set(where)}"


def test_recording_and_evaluation_on_ray_equal_the_serial_ones(cluster: Cluster,
                                                                tmp_path: Path) -> None:
    import minari

    from sfm_envs.recording.common import minari_path
    from sfm_envs.recording.record import record
    from sfm_toolkit.skills import extract
    from sfm_toolkit.wander_skills import evaluate

    kw = dict(episodes=4, seed=3, max_episode_steps=200, data_path=tmp_path, progress=False,
              stream=open(os.devnull, "w"))  # noqa: SIM115
    record("sfm_envs/Wander-v0", "test/ray/serial-v0", **kw)
    record("sfm_envs/Wander-v0", "test/ray/ray-v0", ray=cluster.address, **kw)
    with minari_path(tmp_path):
        a = list(minari.load_dataset("test/ray/serial-v0").iterate_episodes())
        b = list(minari.load_dataset("test/ray/ray-v0").iterate_episodes())
    assert len(a) == len(b) == 4
    for x, y in zip(a, b, strict=True):
        assert np.array_equal(x.actions, y.actions)
        for k in x.observations:
            assert np.array_equal(x.observations[k], y.observations[k]), k
    lib = extract(["test/ray/serial-v0"], data_path=tmp_path).library
    one, _, _ = evaluate(lib.policy, [0, 1, 2], 150)
    ray_, _, _ = evaluate(lib.policy, [0, 1, 2], 150, ray=cluster.address)
    assert one.keys() == ray_.keys()
    for k in one:
        assert np.array_equal(one[k], ray_[k], equal_nan=True), k


def _client_server_errors(temp: str) -> str:
    """The tails of the head's client-server logs (why a client's server did not start)."""
    logs = sorted(Path(temp).glob("session_latest/logs/ray_client_server*.err"))
    return "\n".join(f"--- {p}\n{p.read_text(errors='replace')[-1500:]}" for p in logs)


RAY_CLIENT_SCRIPT = """
import json, sys, time
from sfm_envs.parallel import run_tasks

def square_slowly(x):
    time.sleep(1.0)
    return x * x

where = []
got = run_tasks(square_slowly, list(range(6)), ray=sys.argv[1], where=where)
print(json.dumps({"got": got, "where": where}))
"""


def test_ray_client_address_runs_the_tasks_on_the_cluster(cluster: Cluster) -> None:
    """``ray://host:port`` (Ray Client, the extra pins it): another process, no Ray of its own,
    runs tasks on the two nodes through the head's client server."""
    pytest.importorskip("grpc", reason="Ray Client needs ray[client] (the ray extra has it)")
    attempts = 0
    while True:
        attempts += 1
        out = subprocess.run([sys.executable, "-c", RAY_CLIENT_SCRIPT, cluster.client],
                             text=True,
                             capture_output=True, timeout=300)
        # Ray's client server starts a server process per client; under load that start has
        # failed once here ("Starting Ray client server failed"), in Ray's code, not ours: a
        # second client then gets its own. Any other failure, or two, fails the test.
        if (out.returncode == 0 or attempts == 2
                or "Starting Ray client server failed" not in out.stderr):
            break
    assert out.returncode == 0, (f"attempt {attempts}: {out.stderr[-2000:]}\n"
                                 + _client_server_errors(cluster.temp))
    res = json.loads(out.stdout.strip().splitlines()[-1])
    assert res["got"] == [x * x for x in range(6)]
    assert len(set(res["where"])) == 2, f"the tasks ran on {set(res['where'])}"
