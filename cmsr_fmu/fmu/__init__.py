"""FMI 2.0 co-simulation layer: the pythonfmu slave (``slave``), its model-description
additions (``model_description``) and the FMU build (``build``).  The physics never imports
this package."""
