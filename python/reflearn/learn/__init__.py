"""The online learners of the method: per-point RBFNN (Eq. 22), P-type ILC, their divergence
guard and the zero-phase filters they share; each takes an iteration and returns the next command."""
