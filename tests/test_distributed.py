"""train.ddpg over several processes (train.distributed, train.launch): resume after a process is
killed, and the bad input that stops such a run before any training. The 2-process result equal
to the 1-process one is tests/test_ddpg.py::test_two_processes_give_the_one_process_result."""

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np

from conftest import with_devices
from test_ddpg import _flags, _params, _tiny
from train import ddpg
from train.launch import free_port


def _launch(config, processes=2, env=None, **popen):
    return subprocess.Popen([sys.executable, "-m", "train.launch", "--processes", str(processes), "--",
                             *_flags(config)], text=True, env=env, **popen)


def _process(config, i, port, n=2, *extra, env=None):
    where = ["--coordinator", f"127.0.0.1:{port}", "--num-processes", str(n), "--process-id", str(i)] if port else []
    return subprocess.Popen([sys.executable, "-m", "train.ddpg", *_flags(config), *where, *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)


def test_a_run_resumes_after_one_process_is_killed(tmp_path):
    # 8 calls, a checkpoint after each, evaluations after calls 4 and 8 (process 0 evaluates
    # while process 1 waits for it: the kill lands mid-run)
    config = _tiny(tmp_path, "cut", total_env_steps=1280, eval_every=640)
    whole = dataclasses.replace(config, out=str(tmp_path / "whole"))
    ddpg.train(whole, log=lambda line: None)

    run = _launch(config, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    pids = None
    deadline = time.monotonic() + 300
    while pids is None and time.monotonic() < deadline:
        line = run.stderr.readline()
        if line.startswith("train.launch:"):
            pids = [int(p) for p in line.split("(pids ")[1].rstrip(")\n").split(", ")]
    checkpoint = tmp_path / "cut" / "checkpoints" / "2"
    while not checkpoint.is_dir() and run.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    os.kill(pids[1], signal.SIGKILL)
    _, err = run.communicate(timeout=120)
    assert run.returncode != 0, "the run ended before the kill"
    assert "train.launch: process 1 of 2 failed (killed by SIGKILL)" in err, err[-2000:]
    done = [int(p.name) for p in (tmp_path / "cut" / "checkpoints").iterdir() if p.name.isdigit()]
    assert 2 <= max(done) < 8

    resumed = _launch(dataclasses.replace(config, resume=True), stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    out, err = resumed.communicate(timeout=600)
    assert resumed.returncode == 0, err[-3000:]
    assert out.startswith(f"resumed {tmp_path / 'cut'} at call {max(done)} of 8")
    for a, b in zip(_params(tmp_path / "whole" / "final_actor"), _params(tmp_path / "cut" / "final_actor")):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-7)
    rows = lambda name: [json.loads(x) for x in (tmp_path / name / "metrics.jsonl").read_text().splitlines()]  # noqa: E731
    assert [(r["env_steps"], r["episodes"]) for r in rows("cut")] == [(r["env_steps"], r["episodes"]) for r in rows("whole")]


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
