"""Stage 4, eval rows -> tidy tables: ``aggregate`` reads every run's rows into the tables the
figures and claims read (pure pandas functions over frames), ``claims`` checks the paper's claims
against them."""
