"""Stage 1, the spec: what to run. ``schema`` is the pydantic schema of a spec file and of the
resolved per-run config a run directory is bound to; ``load`` reads spec files into it (include,
merge, ``KEY=VALUE`` overrides, resolution into runs)."""
