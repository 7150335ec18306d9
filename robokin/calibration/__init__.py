"""Calibrating an arm from measured poses: the pipeline (``pipeline``), what can be fitted
(``parameters``, ``chain_model``), start values (``registration``), what the poses can tell
apart (``identifiability``), residuals and solver (``residuals``, ``least_squares``,
``prior``), the choice of model (``selection``), the result and its advice (``result``,
``advice``), the written files (``report``, ``readback``) and synthetic data
(``simulation``)."""
