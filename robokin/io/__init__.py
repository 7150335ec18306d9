"""Files in and out: safe writes (``files``), the fast CSV block reader (``csv_block``),
measurement files (``measurements``), pose files (``pose_files``) and one run's output set
(``provenance``)."""
