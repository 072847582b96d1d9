"""The Drake systems: the plant, the LbCS controller and its mode groups, the CBF-QP baseline,
the SceneGraph registration, the Meshcat views, and the builders that wire them
(:mod:`lbcs_drake.systems.builders`).

Imports from :mod:`lbcs_drake.model` and :mod:`lbcs_drake.config` only.
"""
