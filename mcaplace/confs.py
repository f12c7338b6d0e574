"""Named configurations (in the manner of hloc's `confs`): the descriptor configurations (`FEATURES`, what
`--features` names, typed) and the recognisers (`RECOGNISERS`, what `--config` names, typed). Nothing
heavy is imported here, so that the command line can offer the names as choices without loading numpy or
scikit-learn.

A new descriptor is one function in `mcaplace.features.registry.DESCRIPTORS` and one entry here. The
configuration that made a model is stored in the model, and a query is described by the same one.
"""

from __future__ import annotations

from mcaplace.featureconf import FeaturesConf
from mcaplace.recognisers import FilterConf, Fusion, Recogniser, Scales, SequenceConf, SVMConf, TrackConf, Verification

FEATURES: dict[str, FeaturesConf] = {
    # Paper section 3.5: PCA of 64x48 histogram-equalised pixels, 38 components (90 % of the variance).
    "pca": FeaturesConf("pca", "raw", size=(64, 48), equalize=True, interpolation="area", pca_components=38),
    # Paper section 3.6: LMgist of the 64x48 image (512 values), then PCA to 32 components.
    "gist": FeaturesConf("gist", "gist", size=(64, 48), equalize=True, interpolation="area", pca_components=32),
}

# Recognisers (`--config`): how the SVM arrays are trained and how their evidence becomes a place, one typed
# configuration per decision rule (mcaplace.recognisers, where each constant is explained). Both are
# built on the same parts: segment SVM arrays at several scales and evidence across scales.
RECOGNISERS: dict[str, Recogniser] = {
    # Measured best on Nordland summer -> winter and a sideways-shifted winter (docs/results.md, docs/recognisers.md):
    # an exemplar SVM per reference frame (segments of one frame; coarser scales added to it, as
    # --segment-sizes 1,2,4, measured slightly worse) with one fixed C and gamma on standardised features (no
    # grid search: cross-validation on 1:N classes picks constant classifiers), negatives from 29 places at
    # least 10 frames away; each SVM's decisions standardised across the query (an SVM that fires for every
    # winter frame says nothing), summed over the scales weighted by 1/size, added at a quarter weight to the
    # contrast-enhanced feature distances; the place filter over the result, measured on full Nordland
    # summer -> winter at its own pace, 1.5x, 0.67x and a mixed profile with stops (docs/recognisers.md); or, with
    # --decision lines, the straight-line sequence search of 20 frames. Every query frame gets a place or
    # "not on this route".
    "default": Fusion(Scales(sizes=(1,)), SVMConf(grid="fixed", C=1.0, gamma=2.0 ** -5, negatives=29, exclusion=10,
                                                 share=64),
                      SequenceConf(), FilterConf(sharpness=0.3), decide="hypotheses", query_cut="size",
                      track=TrackConf()),
    # The paper (Chen et al., ICRA 2014; docs/method.md steps 1-7): 15, 40 and 85 segments per traverse, C and
    # gamma by 5-fold cross-validation over the paper's grid, 9 negative segments, logistic firing scores,
    # the query cut into as many segments as the reference, and multi-scale verification (an answer only
    # where every scale agrees, else "no coherent match").
    "paper": Verification(Scales(counts=(15, 40, 85)), SVMConf(grid="paper", negatives=9, exclusion=0),
                          query_cut="count"),
}
