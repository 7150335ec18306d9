"""Files in and out: safe writes (``files``), the fast CSV block reader and the cells the CSV
readers share (``csv_block``), the lines of a TOML file's keys (``toml_lines``), measurement
files (``measurements``), pose files (``pose_files``) and one run's output set
(``provenance``)."""
