"""The online learners of the method: per-point RBFNN (Eq. 22), P-type ILC, the C learner FMU behind
the same interface, their divergence guard and zero-phase filters; each maps an iteration to the next command."""
