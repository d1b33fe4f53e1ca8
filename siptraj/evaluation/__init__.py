"""The evaluation room: metrics, evaluation of a trained model against baselines, projection of
infeasible modes, prediction tables, the Argoverse 1 report and plots. It reads model folders
(:mod:`siptraj.model.folder`) and never the training room."""
