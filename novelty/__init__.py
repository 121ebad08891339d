"""EPSNoDe: features, the autoencoder, training, scores, maps, KDE/KL."""

# The paper's feature variants: ranges; ranges + moving-average CIR peaks; ranges + CIR PCA; and
# epsnode's ranges + each anchor's first-path power deficit.
VARIANTS = ("rng", "ma", "pca", "rng-fp")

# Share of training vectors whose input gets synthetic NLoS (1..n anchors' ranges lengthened by
# 5 cm - 3 m; see novelty.detector.nlos_corruption) while the target stays clean - a denoising
# autoencoder, epsnode's extension of the paper (0 trains the paper's plain autoencoder). Chosen
# among 0.5 / 0.65 / 0.8 on the simulated cases B and C of simulator version 1 (commit 0e013ac), with
# the earlier one-anchor corruption; see the README for how it holds on the current simulator.
DEFAULT_CORRUPTION = 0.65
