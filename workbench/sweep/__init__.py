"""``workbench sweep``: a grid of converter variants, each designed and judged as its own study
(:mod:`workbench.sweep.run`)."""
