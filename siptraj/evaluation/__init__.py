"""The evaluation room: metrics, evaluation of a trained model against baselines, prediction
tables, the Argoverse 1 report and plots."""
