"""Studies built on the model API (paper reproduction, ...)."""
