"""The training room: the objective (:mod:`siptraj.training.losses`) and the loop
(:mod:`siptraj.training.train`)."""
