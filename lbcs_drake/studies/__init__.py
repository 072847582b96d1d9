"""Studies of many runs: sweeps (local processes or Dask) and the random obstacle fields.

The top floor below the command line: imports from every floor below.
"""
