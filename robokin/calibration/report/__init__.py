"""What a calibration writes for people and tools: the model files and ``calibration.json``
(``files``), the PNG (``chart``) and ``calibration.html`` (``html``, ``figures``, ``svg``),
both in the unit of ``units``."""
