"""Checkpoint on signal: submitit's USR2 becomes "save at the next safe point, then requeue".

submitit sends ``USR2`` ``signal_delay_s`` seconds before the time limit (and on preemption). Its
own handler would requeue at once and lose everything since the last periodic checkpoint; the
training loop instead polls :meth:`StopRequest.requested` between an update and the next rollout,
where the learning state is complete, saves there, and only then hands over to submitit.
"""

from __future__ import annotations

import signal
import sys
import threading
from typing import Any


class StopRequest:
    """Turns submitit's immediate USR2 handler into "checkpoint at the next safe point, then requeue".

    ``requested()`` is what the training loop polls after each update. The env worker processes
    must survive the signal: SLURM signals every process of the step, and USR2 terminates a
    process that does not handle it. :meth:`install` therefore blocks USR2 in the main thread, so
    that every worker created afterwards (fork, forkserver or spawn) inherits a mask that blocks
    it, and starts an idle helper thread that keeps it unblocked: the kernel delivers the signal
    to that thread, and Python runs the handler in the main thread as usual.
    """

    def __init__(self, grace_s: float) -> None:
        self.grace_s = max(1.0, grace_s)
        self.signum: int | None = None
        self._previous: Any = None
        self._previous_alarm: Any = None
        self._idle = threading.Event()

    def install(self) -> None:
        self._previous = signal.getsignal(signal.SIGUSR2)
        self._previous_alarm = signal.getsignal(signal.SIGALRM)
        signal.signal(signal.SIGUSR2, self._on_signal)
        # Started before the main thread blocks USR2, so it inherits the unblocked mask.
        threading.Thread(target=self._idle.wait, name="m3l-usr2-receiver", daemon=True).start()
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGUSR2})

    def _on_signal(self, signum: int, frame: Any) -> None:
        if self.signum is not None:
            return
        self.signum = signum
        print(f"m3l: caught {signal.Signals(signum).name}; checkpointing at the next safe point "
              f"(at most {self.grace_s:.0f} s)", file=sys.stderr, flush=True)
        # The deadline fires in the main thread through SIGALRM (a thread cannot sys.exit it).
        signal.signal(signal.SIGALRM, self._on_deadline)
        signal.setitimer(signal.ITIMER_REAL, self.grace_s)

    def _on_deadline(self, signum: int, frame: Any) -> None:
        print("m3l: no safe point before the grace period ended; requeuing from the newest "
              "periodic checkpoint", file=sys.stderr, flush=True)
        self.hand_over()

    def requested(self) -> bool:
        return self.signum is not None

    def hand_over(self) -> None:
        """Let submitit's own handler run now: it calls ``checkpoint()``, requeues and exits."""
        signal.setitimer(signal.ITIMER_REAL, 0)
        previous = self._previous
        if callable(previous):
            previous(self.signum or signal.SIGUSR2, None)
        raise SystemExit(-1)  # no submitit handler (not under submitit): just stop

    def uninstall(self) -> None:
        signal.setitimer(signal.ITIMER_REAL, 0)
        if self._previous is not None:
            signal.signal(signal.SIGUSR2, self._previous)
        if self._previous_alarm is not None:
            signal.signal(signal.SIGALRM, self._previous_alarm)
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGUSR2})
        self._idle.set()
