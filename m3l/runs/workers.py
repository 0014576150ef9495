"""The env worker processes of a training run: started deaf to a terminal's Ctrl-C, and ended
without waiting on them after one, so that a Ctrl-C stops the trainer alone and cleanly."""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator
from multiprocessing import resource_tracker

from stable_baselines3.common.vec_env import SubprocVecEnv, VecEnv, VecEnvWrapper


@contextlib.contextmanager
def sigint_blocked() -> Iterator[None]:
    """SIGINT blocked in this thread while env workers start, so that they inherit the mask
    (fork, forkserver and spawn alike) and never see a Ctrl-C.

    A terminal's Ctrl-C reaches the whole process group; workers that took it would each die or
    print a traceback, and the trainer's close would then wait on dead pipes. Blocked rather than
    ignored: a Ctrl-C in the meantime stays pending and interrupts the trainer once unblocked.
    multiprocessing's resource tracker is started first because starting it unblocks SIGINT in
    the calling thread, which would hand an unmasked forkserver (and its workers) the signal.
    """
    if not hasattr(signal, "pthread_sigmask") or threading.current_thread() is not threading.main_thread():
        yield
        return
    resource_tracker.ensure_running()
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


def close_envs(env: VecEnv, interrupted: bool) -> None:
    """Close the envs; after a Ctrl-C, end the workers instead of asking them to close: a step
    may be half received, and SubprocVecEnv.close would wait for replies that never come."""
    base = env
    while isinstance(base, VecEnvWrapper):
        base = base.venv
    if not (interrupted and isinstance(base, SubprocVecEnv)):
        env.close()
        return
    for process in base.processes:
        process.terminate()
    for process in base.processes:
        process.join(timeout=10)
    for remote in base.remotes:
        remote.close()
    base.closed = True
