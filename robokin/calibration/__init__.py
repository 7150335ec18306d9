"""Calibrating an arm from measured poses.

:func:`~robokin.calibration.pipeline.calibrate` runs the stages: its options (``options``),
the prepared problem (``problem``: the model of what can be fitted, ``parameters`` and
``chain_model``; its start, ``start`` and ``registration``; what the poses can tell apart,
``identifiability``), the fit until what the measurements resolve settles (``settle``, over
``solve``, ``residuals``, ``least_squares`` and ``prior``), its ``statistics`` and the result
(``assemble``, ``result``, with the "before" of ``setup_fit``).  Around it: the choice of
model (``selection``), advice (``advice``), the written files (``report``, ``readback``) and
synthetic data (``simulation``); one named model is fitted by ``fixed``.
"""
