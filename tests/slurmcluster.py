"""A private one-node SLURM cluster (the scripts in tests/slurm/), started and stopped here.

Shared by tests/test_slurm.py (its module fixture) and scripts/slurm_faults.py (the SLURM column
of docs/reliability.md), so that both talk to the cluster the same way.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import subprocess
import tempfile
from collections.abc import Iterator
from pathlib import Path

SCRIPTS = Path(__file__).resolve().parent / "slurm"
EXIT_NOT_INSTALLABLE = 3  # tests/slurm/install.sh: the daemons cannot run on this machine


class Cluster:
    def __init__(self, state: Path, env: dict[str, str]) -> None:
        self.state, self.env = state, env

    def with_env(self, **extra: str) -> Cluster:
        """The same cluster, its client commands (and so the jobs they submit) run with ``extra``."""
        return Cluster(self.state, {**self.env, **extra})

    def run(self, cmd: list[str], timeout: float = 120, check: bool = True, **kw) -> subprocess.CompletedProcess:
        out = subprocess.run(cmd, env=self.env, capture_output=True, text=True, timeout=timeout,
                             check=False, **kw)
        if check and out.returncode != 0:
            raise AssertionError(f"{' '.join(map(str, cmd))} -> {out.returncode}\n"
                                 f"stdout:\n{out.stdout[-4000:]}\nstderr:\n{out.stderr[-6000:]}")
        return out

    def job_state(self, job_id: str) -> str:
        out = self.run(["squeue", "-h", "--states=all", "-o", "%T", "-j", job_id], check=False)
        return out.stdout.strip()

    def job_fields(self, job_id: str) -> dict[str, str]:
        """``scontrol show job``'s KEY=VALUE fields (JobState, ExitCode, Restarts, ...): what a
        cluster without accounting (no sacct) keeps of a job for MinJobAge seconds."""
        out = self.run(["scontrol", "show", "job", "-o", job_id], check=False)
        return dict(f.split("=", 1) for f in out.stdout.split() if "=" in f)

    def logs(self) -> str:
        parts = []
        for log in sorted((self.state / "log").glob("*.log")):
            parts.append(f"--- {log.name}\n" + "\n".join(log.read_text(errors="replace").splitlines()[-25:]))
        return "\n".join(parts)


def install() -> str | None:
    """Debian's Slurm and MUNGE installed (tests/slurm/install.sh); the reason they cannot run
    here, or None. A failed install that should have worked raises."""
    inst = subprocess.run(["bash", str(SCRIPTS / "install.sh")], capture_output=True, text=True, timeout=900,
                          check=False)
    if inst.returncode == EXIT_NOT_INSTALLABLE:
        return inst.stderr.strip()
    if inst.returncode != 0:
        raise RuntimeError(f"installing slurm-wlm/munge failed:\n{inst.stderr[-3000:]}")
    return None


@contextlib.contextmanager
def started() -> Iterator[Cluster]:
    """configure.sh, start.sh, and stop.sh on the way out (also on failure); the daemons also
    stop when this process dies without its teardown (start.sh's WATCH_PID)."""
    # A short path: the MUNGE socket lives inside it (unix socket paths are limited to 107 bytes).
    state = Path(tempfile.mkdtemp(prefix="m3l-slurm-", dir="/tmp"))
    env = {**os.environ, "SLURM_CONF": str(state / "slurm.conf"), "OMP_NUM_THREADS": "1",
           "PATH": f"{state / 'bin'}:{os.environ.get('PATH', '')}:/usr/sbin", "MUJOCO_GL": "egl"}
    env.pop("SLURM_JOB_ID", None)  # in case this process itself runs inside a SLURM job
    try:
        subprocess.run(["bash", str(SCRIPTS / "configure.sh"), str(state)], check=True,
                       capture_output=True, text=True, timeout=60)
        start = subprocess.run(["bash", str(SCRIPTS / "start.sh"), str(state)], capture_output=True,
                               text=True, timeout=120, check=False,
                               env={**env, "WATCH_PID": str(os.getpid())})  # no daemons outlive us
        assert start.returncode == 0, f"the SLURM daemons did not start:\n{start.stdout}\n{start.stderr[-6000:]}"
        yield Cluster(state, env)
    finally:
        subprocess.run(["bash", str(SCRIPTS / "stop.sh"), str(state)], capture_output=True, timeout=120,
                       check=False)
        shutil.rmtree(state, ignore_errors=True)
