"""Analysis of the assembled model, numerics only (model.md §11): static equilibrium
(``equilibrium``), linearization and classified modes (``linear``), the beating predictor and
the paper's design rule (``beating``), and the linear state-space plant (``statespace``).
The command line over them is in ``cmsr_fmu.cli``."""
