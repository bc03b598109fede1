"""reflearn: learn a better reference for a closed-loop motion stage (Li et al. 2022),
packaged as FMI co-simulation components."""
__version__ = "0.1.0"
