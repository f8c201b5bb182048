"""`motion trace`: read a recorded CAN trace back, decode it with the axes' drive profiles,
check it against the configured limits and plot it.

- ``frames``: any python-can log file into one table of numpy arrays;
- the profile decodes the table into per-axis series (CiA 402: ``drive/cia402_trace.py``);
- ``check``: the figures and the violations, vectorized;
- ``plot``: command against actual, velocity, following error, the SYNC period.
"""
