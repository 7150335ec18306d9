"""Forward kinematics: the reference on Pinocchio (``reference``), the batched kernels and
their backend choice (``batch``, ``_numba``), and a chain as elementary steps (``serial``).

Kernels never import the calibration."""
