"""train.ddpg over several processes (train.distributed, train.launch): the bad input that stops
such a run before any training. The runs themselves (2 processes give the 1-process result, and
resume after one is killed) are in tests/test_ddpg.py beside the 1-process run they compare with."""

import os
import subprocess
import sys
import time

from conftest import with_devices
from test_ddpg import LAUNCH, _flags, _tiny
from train.launch import free_port


def _launch(config, env=None, **popen):
    return subprocess.Popen(LAUNCH + _flags(config), text=True, env=env, **popen)


def _process(config, i, port, n=2, *extra, env=None):
    where = ["--coordinator", f"127.0.0.1:{port}", "--num-processes", str(n), "--process-id", str(i)] if port else []
    return subprocess.Popen([sys.executable, "-m", "train.ddpg", *_flags(config), *where, *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)


def test_processes_given_different_flags_stop_before_training(tmp_path):
    """Also the cluster JAX detects (--coordinator auto): two tasks of a SLURM job, as srun
    describes them, on this machine."""
    config = _tiny(tmp_path, "differ")
    slurm = dict(SLURM_JOB_ID=str(os.getpid()), SLURM_STEP_NODELIST="localhost", SLURM_NTASKS="2")
    procs = [_process(config, i, None, 2, "--coordinator", "auto", *extra,
                      env={**os.environ, **slurm, "SLURM_PROCID": str(i), "SLURM_LOCALID": str(i)})
             for i, extra in ((0, ()), (1, ("--updates-per-step", "3")))]
    for p in procs:
        _, err = p.communicate(timeout=300)
        assert p.returncode == 1
        assert "updates_per_step is 3 in process 1 but 2 in process 0" in err, err[-2000:]
    assert not (tmp_path / "differ" / "checkpoints").exists()


def test_an_unreachable_coordinator_is_named_within_the_timeout(tmp_path):
    port = free_port()  # nothing listens there
    t0 = time.monotonic()
    p = _process(_tiny(tmp_path, "alone"), 1, port, 2, "--cluster-timeout-s", "3")
    _, err = p.communicate(timeout=120)
    assert p.returncode == 1
    assert (f"error: process 1 of 2: coordinator 127.0.0.1:{port} did not form the run within 3 s "
            "(--cluster-timeout-s): nothing answers there") in err, err[-2000:]
    assert time.monotonic() - t0 < 60


def test_shards_that_do_not_divide_over_the_processes_devices_and_a_missing_bc_actor_are_named(tmp_path):
    # 2 processes of 2 devices each: 2 shards cannot give every device its part
    run = _launch(_tiny(tmp_path, "devices"), env=with_devices(2), stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    _, err = run.communicate(timeout=300)
    assert run.returncode == 1
    assert "shards: 2 shards do not divide over the 4 devices of 2 processes (2, 2 each)" in err, err[-2000:]
    run = _launch(_tiny(tmp_path, "bc", init_actor="bc"), stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    _, err = run.communicate(timeout=300)
    assert run.returncode == 1
    assert f"process 0: init_actor: {tmp_path / 'bc' / 'bc'} holds no BC actor" in err, err[-2000:]
    assert not (tmp_path / "bc" / "checkpoints").exists()
