"""mcaplace: multi-scale SVM place recognition (Chen et al., ICRA 2014) on MCAP recordings."""

__version__ = "0.2.0"
