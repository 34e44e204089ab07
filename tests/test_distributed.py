"""Sweeps and multi-start calibrations across processes with ``jax.distributed`` (issue 20): two local
processes on 127.0.0.1, each with one CPU device, split a sweep's batch and a calibration's starts; every
process gets all members' records and all starts' fits, equal to the single process's to round-off."""

import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

WORKER = Path(__file__).with_name("distributed_worker.py")


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _env():
    env = dict(os.environ)
    env.pop("XLA_FLAGS", None)  # one CPU device per process: the batch must cross processes, not devices
    env["PYTHONPATH"] = str(WORKER.parent.parent) + os.pathsep + env.get("PYTHONPATH", "")
    return env


@pytest.mark.slow  # 220 s on 2 cores: three processes (two distributed, one reference) compile a sweep and a fit
def test_a_sweep_over_two_processes_equals_the_single_process_sweep(tmp_path):
    # Reference: the same sweep in one process. The members are independent runs and each is computed
    # whole on one device, so the two-process result must equal it to round-off: measured 4.6e-16 of
    # max|pw| (a batch of 3 per device vectorizes differently from one of 6); bar 1e-12.
    port = _free_port()
    procs = [subprocess.Popen([sys.executable, str(WORKER), str(port), str(i), str(tmp_path / "two.npz")],
                              env=_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
             for i in range(2)]
    single = subprocess.run([sys.executable, str(WORKER), "--single", str(tmp_path / "one.npz")], check=False, env=_env(),
                            capture_output=True, text=True, timeout=600)
    outs = [p.communicate(timeout=600)[0] for p in procs]
    assert all(p.returncode == 0 for p in procs), outs
    assert single.returncode == 0, single.stdout + single.stderr
    two, one = np.load(tmp_path / "two.npz"), np.load(tmp_path / "one.npz")
    assert int(two["processes"]) == 2 and int(two["devices"]) == 2 and int(one["processes"]) == 1
    np.testing.assert_array_equal(two["times"], one["times"])
    keys = [k for k in one.files if k.endswith(".pw")]
    assert keys
    for k in keys:
        assert two[k].shape == one[k].shape == (6, one["times"].size)
        scale = float(np.abs(one[k]).max())
        assert scale > 0
        assert float(np.abs(two[k] - one[k]).max()) <= 1e-12 * scale
    # the multi-start fit: start 0 on process 0, start 1 on process 1 (the single process ran both); both
    # reach the k of the data (3e-6, noise-free: bar 1e-6 relative) and the tables agree to the solver's
    # tolerance (1e-8 relative steps: bar 1e-9 of k)
    assert list(two["local"]) == [0] and list(one["local"]) == [0, 1]
    np.testing.assert_allclose(two["fitted"][:, 0], 3e-6, rtol=1e-6)
    np.testing.assert_allclose(two["fitted"], one["fitted"], rtol=1e-9)
