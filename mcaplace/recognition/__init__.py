"""The method: segmentation, the SVM arrays and their solver, multi-scale verification, the sequence
search and the default recogniser, the model format. numpy in, numpy out; the paper's vocabulary."""
