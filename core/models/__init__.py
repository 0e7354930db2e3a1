"""The learned models: batched ensembles (``ensemble``), the dynamics T, R, D (Eq. 1-2), the Blocker
(Eq. 7), the actor pi_theta and the running normalisers they share."""
