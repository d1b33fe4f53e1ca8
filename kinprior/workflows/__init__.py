"""Workflows that combine the rooms below for the command line and for users' files.

* :mod:`kinprior.workflows.describe`: ``kinprior describe``'s per-track summary (table, CSV, JSON).
* :mod:`kinprior.workflows.review`: audit / project a whole prediction file against its tracks.
* :mod:`kinprior.workflows.track_review`: judge tracks themselves (``kinprior audit --tracks``).
* :mod:`kinprior.workflows.tolerances`: the command line's named tolerance policies.
"""
