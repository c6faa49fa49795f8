"""Command-line tooling around the library (``sb3-softcon <command>``): the benchmark harness, demonstrator training
and demo recording, threshold calibration, throughput, update diagnostics and the quickstart."""
