"""Handing results to other tools: the learned reference (CSV, .mat, player FMU), the loop as an
SSP / OSP system, and the trained DNN generator as a self-contained C FMU."""
