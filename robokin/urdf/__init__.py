"""URDF files: written from a DH table (``write``), checked (``check``), read as a serial
chain (``read``) and turned into a DH table (``to_dh``), edited in place (``edit``), a URDF
chain as a calibration model (``arm``), real robots' files (``examples``) and Universal
Robots' kinematics YAML (``ur_kinematics``)."""
