"""EPSNoDe: features, the autoencoder, training, scores, maps, KDE/KL."""

# The paper's feature variants: ranges; ranges + moving-average CIR peaks; ranges + CIR PCA; and
# epsnode's ranges + each anchor's first-path power deficit.
VARIANTS = ("rng", "ma", "pca", "rng-fp")

# Share of training vectors whose input gets one anchor's range lengthened by up to 1 m while the
# target stays clean - a denoising autoencoder, epsnode's extension of the paper (0 trains the
# paper's plain autoencoder). Chosen among 0.5 / 0.65 / 0.8 on the simulated cases B and C of
# simulator version 1 (commit 0e013ac); see the README for how it holds on the current simulator.
DEFAULT_CORRUPTION = 0.65
