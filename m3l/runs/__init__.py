"""Stage 2, runs and their checkpoints: a resolved config becomes a trained run directory.

``train`` is the training loop (``progress`` what it shows, ``workers`` its env processes);
``checkpoint`` the one format of a checkpoint (written atomically, loaded without unpickling
code); ``rundir`` the names of every file of a run directory and ``state`` what is in one (todo,
partial, done or stale against the spec); ``device`` the device a run asks for, checked and
announced; ``tracking`` TensorBoard and W&B; ``launch`` local and SLURM launching, with ``lock``
(one trainer per run directory) and ``preemption`` (checkpoint on SLURM's signal). ``cost``,
``calibration`` and ``measure`` say what a spec's runs will cost before they start (the
estimate and the cost guard, and the machine constants they rest on).
"""
