"""Evaluation: Figure 8's interception protocol (``intercept_eval``) and run comparison (``run_compare``);
the benchmarks behind ``mbhi bench`` live apart from the product, in ``benchmarks/``."""
