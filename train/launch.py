"""Several processes of one run on this machine: `python -m train.launch --processes 2 -- ARGS`.

Starts `python -m train.ddpg ARGS` (or --module) once per process, each told the coordinator
(127.0.0.1 and a free port), the process count and its number, as a cluster's launcher would
(docs/training.md gives the recipe for several machines). Process 0's output is shown as it
is, the others' with "[process N]" before each line. When one process fails, the launcher stops
the others at once and ends with the failing process named and its exit status; Ctrl-C, SIGTERM
and SIGHUP stop them all as well. ARGS are checked once, before any process starts, where the
module is one of this project's with a `parse_config(argv)` (train.ddpg is): a bad flag is one
usage message, not one per process. (Another module is not imported here: its import may run it.)
"""

from __future__ import annotations

import dataclasses
import importlib
import signal
import socket
import subprocess
import sys
import threading
import time

from jaxnav import flags
from jaxnav.flags import integer, require

GRACE_S = 10.0  # how long a stopped process gets to leave before it is killed
PACKAGES = ("train", "jaxnav", "eval", "detector")  # this project's: importing a module of them runs nothing
STOP_SIGNALS = (signal.SIGTERM, signal.SIGHUP)  # besides Ctrl-C's SIGINT: the launcher stops every process


class _Stopped(Exception):
    """The launcher got one of STOP_SIGNALS."""


def _raise_stopped(signum, frame):
    raise _Stopped(signum)


@dataclasses.dataclass(frozen=True)
class LaunchConfig:
    """Settings of `python -m train.launch` (ARGS, after `--`, go to every process unchanged)."""

    processes: int = 2
    """Processes to start, numbered 0 to processes - 1; each sees this machine's default devices
    (one CPU device each on a CPU)."""
    port: int = 0
    """Port of process 0's coordination service on 127.0.0.1 (0: a free one)."""
    module: str = "train.ddpg"
    """The command each process runs (python -m MODULE ARGS --coordinator ... --num-processes ...
    --process-id ...)."""

    def __post_init__(self):
        integer("processes", self.processes, 1)
        integer("port", self.port, 0)
        require("port", self.port, self.port < 65536, "a port number below 65536 (0: a free one)")
        require("module", self.module, bool(self.module) and all(p.isidentifier() for p in self.module.split(".")),
                "a module name such as train.ddpg")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _status(code: int) -> str:
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit status {code}"


def _relay(stream, prefix: str, out) -> None:
    for line in iter(stream.readline, ""):
        if not line.startswith("[Gloo]"):  # gloo's "Rank N is connected to M peer ranks"
            out.write(prefix + line)
            out.flush()


def launch(config: LaunchConfig, args: list[str], log=None) -> int:
    """Runs the processes to their end; returns 0, or the exit status of the first to fail."""
    log = log or (lambda line: print(line, file=sys.stderr, flush=True))
    port = config.port or free_port()
    procs, relays = [], []
    previous = {s: signal.signal(s, _raise_stopped) for s in STOP_SIGNALS}
    try:
        return _run(config, args, port, procs, relays, log)
    except _Stopped as e:  # only this process got it: the others are sent SIGINT, as Ctrl-C sends them
        signum = e.args[0]
        for s in STOP_SIGNALS:  # a second signal does not cut the stopping short
            signal.signal(s, signal.SIG_IGN)
        log(f"train.launch: got {signal.Signals(signum).name}; stopping the {len(procs)} processes")
        _stop(procs)
        return 128 + signum
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


def _run(config: LaunchConfig, args: list[str], port: int, procs: list, relays: list, log) -> int:
    for i in range(config.processes):
        command = [sys.executable, "-u", "-m", config.module, *args, "--coordinator", f"127.0.0.1:{port}",
                   "--num-processes", str(config.processes), "--process-id", str(i)]
        proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, bufsize=1)
        procs.append(proc)
        prefix = "" if i == 0 else f"[process {i}] "
        for stream, out in ((proc.stdout, sys.stdout), (proc.stderr, sys.stderr)):
            relays.append(threading.Thread(target=_relay, args=(stream, prefix, out), daemon=True))
            relays[-1].start()
    log(f"train.launch: {config.processes} processes of python -m {config.module}, coordinator 127.0.0.1:{port} "
        f"(pids {', '.join(str(p.pid) for p in procs)})")
    try:
        while not _failed(procs) and any(p.poll() is None for p in procs):
            time.sleep(0.1)
    except KeyboardInterrupt:  # the processes got the same SIGINT: they save nothing more and leave
        _stop(procs)
        return 130
    failed = _failed(procs)
    running = [i for i, p in enumerate(procs) if p.poll() is None]
    _stop(procs)
    for t in relays:
        t.join(timeout=2)
    if not failed:
        return 0
    first, *also = failed
    log(f"train.launch: process {first} of {config.processes} failed ({_status(procs[first].returncode)})"
        + "".join(f"; process {i} failed too ({_status(procs[i].returncode)})" for i in also)
        + (f"; stopped process{'es' if len(running) > 1 else ''} {', '.join(map(str, running))}" if running else ""))
    return procs[first].returncode if procs[first].returncode > 0 else 1


def _failed(procs) -> list[int]:
    """The processes that ended badly, those killed by a signal first: a process that loses a
    peer fails in its next collective, often before the launcher sees the peer gone."""
    failed = [i for i, p in enumerate(procs) if p.poll() not in (None, 0)]
    return sorted(failed, key=lambda i: (procs[i].returncode > 0, i))


def _stop(procs) -> None:
    """SIGINT to those still running (train.ddpg leaves with its checkpoint), SIGKILL after GRACE_S."""
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    deadline = time.monotonic() + GRACE_S
    for p in procs:
        try:
            p.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def main(argv=None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    cut = argv.index("--") if "--" in argv else len(argv)
    config = flags.parse(LaunchConfig, argv[:cut], "python -m train.launch", __doc__.splitlines()[0])
    args = argv[cut + 1:]
    ours = config.module.split(".")[0] in PACKAGES
    parse = getattr(importlib.import_module(config.module), "parse_config", None) if ours else None
    if parse is not None:
        parse(args)  # a bad flag ends here, with the module's one usage message
    sys.exit(launch(config, args))


if __name__ == "__main__":
    main()
