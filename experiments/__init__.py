"""The scenario files of hrqp's experiments (TOML, :mod:`hrqp.scenarios`).

Installed as the package data ``hrqp.experiments``: :func:`hrqp.scenarios.load_scenario` finds
them by name (``"limits10"``) from any directory.
"""
