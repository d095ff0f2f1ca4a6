"""Controllers designed from the linear plant (model.md §12): the measurement set
(``measurements``), the LQG design with integral action about an inverse-statics operating point
(``design``, which needs the model), the designed law as data (``law``), its runtime
(``controller``) and the closed loop on the model API (``loop``).  Only ``measurements``, ``law``
and ``controller`` run inside the controller FMU (numpy only); this package file imports nothing,
so that importing them does not bring in the model."""
