"""Learning on a real stage, trial by trial, from recorded files (`reflearn trial`): recordings read
and aligned, reference tables written within the stage's limits, the trial folder's state.

A stage whose controller cannot host an FMU offers a wave generator (a table of set points)
and a data recorder (the measured position afterwards). This subpackage closes the learning
loop through those files:

- recording: read one recorded trial (CSV or .mat) as data, convert its units, check it
  (NaN, Inf, gaps, saturation, length), estimate the trigger offset and resample it onto the
  reference's time base.
- tables: write a reference as the files a stage controller takes (CSV, .mat, one value
  per line).
- limits: clamp a reference to the stage's stroke and rate, and say where.
- state: the trial folder: which trial comes next, the learner's state, the recordings
  already used; written atomically, refusing duplicates and old recordings.
- session: the commands `trial start | update | status | excite`.
- training: the offline DNN from the recordings of `trial excite`'s tables.
"""
