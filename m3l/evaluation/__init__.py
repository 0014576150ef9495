"""Stage 3, checkpoints -> eval rows: ``protocol`` walks the evaluated checkpoints x conditions x
episodes with common random numbers across methods, ``episode`` plays each one, ``evaluate``
writes a run's ``eval.csv`` from them and ``video`` draws the same episodes as MP4s."""
