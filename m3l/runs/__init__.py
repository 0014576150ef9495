"""Stage 2, runs and their checkpoints: a resolved config becomes a trained run directory.

``train`` is the training loop (``progress`` what it shows, ``workers`` its env processes),
``checkpoint`` the one format of a checkpoint (written atomically, loaded without unpickling code),
``rundir`` the names of every file of a run directory, ``device`` the device a run asks for,
checked and announced, ``tracking`` TensorBoard and W&B, ``launch`` local and SLURM launching. ``cost``, ``calibration``
and ``measure`` say what a spec's runs will cost before they start (the estimate, the cost guard
and the machine constants it rests on).
"""
