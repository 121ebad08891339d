"""EPSNoDe: features, the autoencoder, training, scores, maps, KDE/KL."""

# Share of training vectors whose input gets one anchor's range lengthened by up to 1 m while the
# target stays clean - a denoising autoencoder, epsnode's extension of the paper (0 trains the
# paper's plain autoencoder). Chosen among 0.5 / 0.65 / 0.8 on the simulated cases B and C.
DEFAULT_CORRUPTION = 0.65
