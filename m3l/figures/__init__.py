"""Stage 5, tables -> figures: plot functions that take tidy result frames (or envs, for the
environment figures) and return matplotlib Figures; ``report`` is the stage that writes them."""
