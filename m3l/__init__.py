"""m3l: a reproduction harness for Masked Multimodal Learning (Sferrazza et al., ICLR 2024).

The folders are the pipeline, and imports only go down it (tests/test_imports.py)::

    commands      run, evaluate, report, calibrate, checkpoint, demo  (python -m m3l.<command>)
    figures/      tables -> figures, and the report stage that writes them
    tables/       eval rows -> tidy tables, claims
    evaluation/   checkpoints -> eval rows, videos
    runs/         resolved config -> run directory: training, checkpoints, launching, cost
    spec/         spec files -> validated, resolved run configs
    envs/ models/ algo/   the tasks, the networks, PPO with the MAE loss
    catalog, methods, atomic   the name tables; the method presets; atomic file writes
"""

__version__ = "0.1.0"
