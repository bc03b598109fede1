"""The online learners of the method: per-point RBFNN (Eq. 22), P-type ILC, the C learner FMU behind
the same interface and their divergence guard (their zero-phase filters: reflearn.signals); each maps an
iteration to the next command."""
