"""Hosting FMUs: the FMU component the master steps (C inner loop), crash isolation in a child
process, safe archive extraction, building our FMUs from fmus/, editing built descriptions, libcosim."""
