"""Evaluation: Figure 8's interception protocol (``intercept_eval``), run comparison (``run_compare``)
and the benchmarks behind ``mbhi bench``."""
