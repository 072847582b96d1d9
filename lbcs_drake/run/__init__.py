"""Running a scenario: :func:`lbcs_drake.run.simulate.simulate`, the run's monitor, the stall
diagnosis, Drake's distance cross-check and the linearization per phase.

Imports from :mod:`lbcs_drake.systems`, :mod:`lbcs_drake.model` and :mod:`lbcs_drake.config`.
"""
