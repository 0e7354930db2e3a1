"""Measurement apart from the product: the benchmarks ``mbhi bench`` runs and the experiments the docs cite.

The product packages (``core``, ``envs``, ``server``, ``labeling_ui``) import nothing from here; modules
here use the product's public interfaces only.
"""
