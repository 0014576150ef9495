"""Stage 3, checkpoints -> eval rows: ``evaluate`` runs the deterministic episodes of every
evaluated checkpoint in both conditions (with common random numbers across methods) and writes a
run's ``eval.csv``; ``video`` records the same episodes as MP4s."""
