"""MPC (Algorithm 1): the objective of Eq. 12-13 (``mpc_objective``) and its interchangeable optimisers,
random shooting, CEM and Grad+CEM (``mpc``)."""
