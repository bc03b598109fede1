"""Handing results to other tools: the learned reference (CSV, .mat, player FMU), the loop as an SSP /
OSP system, the DNN generator and the learning method as self-contained C FMUs."""
