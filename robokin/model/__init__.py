"""The arm as data: expressions over named parameters, DH tables and their files, the
built-in arms (``arms/``), rotations and transforms, units, and the shared lists of choices.

Nothing here imports Pinocchio, the URDF tools or the calibration."""
