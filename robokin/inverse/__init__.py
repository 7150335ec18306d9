"""Inverse kinematics: the chain it drives (``arm``), the solver (``solve``), closed forms
(``closed_form``), a calibration's set-up frames (``frames``), its files (``files``) and the
compiled kernel (``_numba``)."""
