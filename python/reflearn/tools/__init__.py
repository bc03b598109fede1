"""The tools around the method: validate (can a vendor FMU be driven?), its probe child,
bench (speed against a C driver) and sweep (many runs on Dask)."""
