"""The tools around the method: validate (can a vendor FMU be driven?), its probe child,
bench and bench_jobs (speed against a C driver; the jobs a user waits for), sweep (many runs on Dask), identify."""
