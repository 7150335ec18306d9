"""Forward kinematics: the reference on Pinocchio (``reference``); the batched kernels,
DH-specialised for tables (``batch``, with ``_numpy_dh`` and ``_numba``) and general for any
chain (``chain_kernels``, with ``_numba_chain``), and their backend and thread choice
(``backend``); and a chain as elementary steps, for the calibration's residuals, Grams and
Jacobians (``serial``, with ``_numba_steps``).

Kernels never import the calibration."""
