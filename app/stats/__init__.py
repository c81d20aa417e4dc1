"""The museum's own numbers: what the station did, counted per day (no Qt, stdlib only).

See :mod:`app.stats.counters`.
"""
