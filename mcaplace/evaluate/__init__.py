"""Evaluation: ground truth, precision-recall sweeps and figures, baselines, pictures. numpy only
(plots use matplotlib); the `evaluate` stage ties them to files."""
