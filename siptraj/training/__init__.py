"""The training room: the objective (:mod:`siptraj.training.losses`), the loop
(:mod:`siptraj.training.train`) and its checkpoints (:mod:`siptraj.training.checkpoints`). It does
not import the evaluation room: the loop scores each epoch with the ``validate`` function it is given."""
