"""Craft models, environment, integrator, manoeuvres and the trial-log format.

A plain numpy/scipy library: nothing here imports a web framework.  Sign conventions
are written once, in docs/model.md, and tested in tests/test_sim_conventions.py.
"""
