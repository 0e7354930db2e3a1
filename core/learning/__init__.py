"""Learning: STEVE (Eq. 3-6), the replay buffer, the five algorithms behind one interface (``agents``)
and the training run of Algorithm 2 (``trainer``) with its sink and run-folder lock."""
