"""The math of the scheme, with no Drake systems: kinematics, the minimum-distance technique,
the total potential L (12) and law (13), the compiled kernel, the CBF baseline's barriers,
the escape's landmarks, the damping boost, the scenario checks and the stall's kind.

Every module here imports only from this floor (and NumPy, numba, pydrake's math).
"""
