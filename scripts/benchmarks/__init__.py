"""The benchmarks of scripts/bench.py, one module per topic; each section is a
``section_*`` function writing into a :class:`benchmarks.common.Report`."""
