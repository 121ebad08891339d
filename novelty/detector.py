"""EPSNoDe as an estimator: fit on nominal recordings, score anything, save and load one file.

(Longer than the ~400 lines a module here keeps to: fitting, scoring, the error estimate and the
model file all read and write the one fitted state of the estimator, as a scikit-learn estimator
keeps its fit, predict and persistence together.)

Scores follow the paper: per anchor e_i = |y_hat_i - y_i| on anchor i's range feature (reported in
metres: the standardised error times that feature's nominal standard deviation), and
e_total = sqrt(sum_i e_i^2). ``block`` scores use each anchor's whole feature block (the range and,
for ``ma``, its CIR peaks; for ``rng-fp``, its first-path power deficit): the root of the summed
squared standardised errors of the block.

What the localiser reads is ``error``: the range error [m] the scores account for,
sum_k alpha_k (score_k - q95_k)+ over e_i and (where the block holds more than the range) the block
score, fitted when the detector is (:func:`data.calibration.calibrate_scores`). Both are needed:
e_i says by how much a range is off when the network can tell, the block score says that a range
is off when only its CIR or power can tell (a range 30 cm long behind a pillar reconstructs as
plausible, its first-path deficit does not).

One exception to reading the scores as they are: a range whose estimated error exceeds the largest
bias the network was trained on is outside its domain, and the reconstruction spreads that error
over the other anchors of the vector (a 6 m bias under a metal plate gave a clean anchor about 1 m).
The other anchors of such a vector are scored again with it treated as missing
(:meth:`EPSNoDe.anchor_errors`).
"""

from __future__ import annotations

import hashlib
import io
import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from numba import njit

from data.atomic import atomic_file
from data.calibration import MAX_BIAS, MIN_BIAS, ScoreScale, calibrate_scores, estimated_error
from data.errors import UserError
from data.radiomap import BANDWIDTH, RadioMap, fit_radio_map
from data.recording import Recording
from novelty import DEFAULT_CORRUPTION, VARIANTS
from novelty.autoencoder import Autoencoder, TrainResult, train
from novelty.features import FeatureError, Features
from novelty.vectors import Vectors, build_vectors

MODEL_FORMAT = "epsnode-model"
# 2: the novelty policy's score scale is part of the model; 3: one scale per score; 4: the radio map
MODEL_VERSION = 5

# Steps of the network's own imputation of a missing anchor (its inputs <- their reconstruction).
# 10, 30 and 100 give the same case-B ATE to 0.01 mm (0.0148 m over the ablation's ten seeds); 1 gives 0.0149.
IMPUTE_STEPS = 30

# The paper's Table 2: the best (E1 = D1, E2, batch size, learning rate) per variant.
# rng-fp is epsnode's (not in the paper): rng's widths per input (2 N = 8 inputs: 30 / 60), and
# batches of 128 at lr 3e-3, which train as well as 32 at 1e-3 in a third of the time (measured).
PAPER_BEST = {
    "rng": (15, 30, 32, 1e-3),
    "ma": (70, 90, 64, 1e-3),
    "pca": (120, 165, 32, 1e-3),
    "rng-fp": (30, 60, 128, 3e-3),
}


class ModelError(UserError):
    """A model file that is truncated, tampered with, or inconsistent with its own config."""


@dataclass
class Config:
    """The estimator's parameters as fitted (the paper's widths filled in): what a model file keeps."""

    features: str
    e1: int
    e2: int
    batch_size: int
    lr: float
    epochs: int
    patience: int
    val_fraction: float
    window: float
    seed: int
    corruption: float = 0.0  # absent from files written before denoising existed: the plain autoencoder
    max_bias: float = MAX_BIAS
    map_bandwidth: float = BANDWIDTH


@dataclass
class Scores:
    """Scores of one recording. Per range row: ``score`` (e_i of the row's anchor in the vector that
    holds the row), ``error`` (the range error [m] its scores account for: what the novelty policy
    reads) and ``e_total``; NaN for rows in no complete vector."""

    score: np.ndarray
    error: np.ndarray
    e_total: np.ndarray
    anchor: np.ndarray  # (V, n_anchors) e_i per vector [m], NaN for incomplete vectors
    block: np.ndarray  # (V, n_anchors)
    total: np.ndarray  # (V,)
    vectors: Vectors = field(repr=False)
    held_out: np.ndarray | None = None  # per row: :meth:`EPSNoDe.held_out_errors` of its anchor (if asked)


@njit(cache=True)
def _dense(h: np.ndarray, w: np.ndarray, b: np.ndarray, relu: bool) -> np.ndarray:
    """h @ w + b (then ReLU), each row summed in the same order however many rows come with it.

    A BLAS matmul tiles by the number of rows, so a row's float32 result would depend on the batch
    it is scored in, and a recording streamed in chunks would not give the bytes of one scored
    whole. Here every output sums its inputs in index order; the loop over outputs vectorises.
    """
    n, k = h.shape
    m = w.shape[1]
    out = np.empty((n, m), np.float32)
    acc = np.empty(m, np.float32)
    for i in range(n):
        acc[:] = b
        for q in range(k):
            hq = h[i, q]
            for j in range(m):
                acc[j] += hq * w[q, j]
        for j in range(m):
            out[i, j] = max(acc[j], np.float32(0.0)) if relu else acc[j]
    return out


# [dB] how much a blocked first path's deficit (rx - fp power) grows in the synthetic NLoS of rng-fp:
# Decawave's rule of thumb reads < 6 dB as LoS and > 10 dB as likely NLoS; Kolakowski's real NLOS
# links have per-link medians of 3-21 dB against 3-7 dB for LOS.
POWER_DEFICIT_RANGE = (3.0, 15.0)


def nlos_corruption(feats: Features, scale: np.ndarray, share: float, max_bias: float):
    """The denoising autoencoder's input corruption: synthetic NLoS on nominal vectors.

    In a share ``share`` of the vectors, k anchors (k uniform in 1..n) are taken as blocked: each
    one's range gets a positive bias (NLoS and multipath only lengthen ranges), log-uniform in
    [MIN_BIAS, max_bias] m so that centimetres and metres are both seen, and, where the variant has
    it, its first-path power deficit grows by U(POWER_DEFICIT_RANGE) dB. The target stays the
    clean vector. Several anchors at once because one obstacle can hide several (case B's plate
    hides all four): trained on single-anchor errors only, the network blames the wrong anchors then.
    """
    cols = torch.as_tensor(feats.range_columns)
    range_scale = torch.as_tensor(scale[feats.range_columns], dtype=torch.float32)
    power_cols = torch.as_tensor(feats.power_columns)
    power_scale = torch.as_tensor(scale[feats.power_columns], dtype=torch.float32)
    n = len(cols)
    log_lo, log_hi = float(np.log(MIN_BIAS)), float(np.log(max(max_bias, MIN_BIAS)))

    def corrupt(xb: torch.Tensor, g: torch.Generator) -> torch.Tensor:
        n_b = len(xb)
        hit_vec = torch.rand(n_b, generator=g) < share
        k = torch.randint(1, n + 1, (n_b, 1), generator=g)
        rank = torch.argsort(torch.rand(n_b, n, generator=g), dim=1)
        hit = (rank < k) & hit_vec[:, None]  # k random anchors of each corrupted vector
        bias = torch.exp(log_lo + torch.rand(n_b, n, generator=g) * (log_hi - log_lo))
        out = xb.clone()
        out[:, cols] += hit * bias / range_scale
        if len(power_cols):
            lo, hi = POWER_DEFICIT_RANGE
            out[:, power_cols] += hit * (lo + torch.rand(n_b, n, generator=g) * (hi - lo)) / power_scale
        return out

    return corrupt


class EPSNoDe:
    """Semi-supervised novelty detector for UWB fingerprints (Albertin et al.).

    Parameters
    ----------
    features : {"rng", "ma", "pca", "rng-fp"}
        Feature variant.
    e1, e2 : int, optional
        Widths of the encoder's layers (D1 = E1); N < E1 < E2. Default: the paper's best (Table 2).
    batch_size, lr : optional
        Adam mini-batch size and learning rate (default: Table 2).
    epochs, patience : int
        Maximum epochs, and epochs without a better validation loss before stopping early.
    val_fraction : float
        Share of the nominal vectors held out for early stopping.
    window : float
        For trajectories: how old [s] an anchor's latest range may be to enter a vector.
    seed : int
        Seeds the split, the initial weights and the batch order.
    progress : bool
        Show the training's progress.
    corruption : float
        Share of the training vectors given a synthetic NLoS error (denoising); 0: the paper's plain autoencoder.
    max_bias : float
        The largest synthetic error [m].
    map_bandwidth : float
        The radio map's smoothing [m] (``data.radiomap``; fitted where every nominal recording has
        ground truth, ``radio_map_``; else ``radio_map_`` is None).
    """

    def __init__(
        self,
        features: str = "rng",
        e1: int | None = None,
        e2: int | None = None,
        batch_size: int | None = None,
        lr: float | None = None,
        epochs: int = 300,
        patience: int = 25,
        val_fraction: float = 0.2,
        window: float = 0.5,
        seed: int = 0,
        progress: bool = False,
        corruption: float = DEFAULT_CORRUPTION,
        max_bias: float = MAX_BIAS,
        map_bandwidth: float = BANDWIDTH,
    ):
        self.features = features
        self.e1 = e1
        self.e2 = e2
        self.batch_size = batch_size
        self.lr = lr
        self.epochs = epochs
        self.patience = patience
        self.val_fraction = val_fraction
        self.window = window
        self.seed = seed
        self.progress = progress
        self.corruption = corruption
        self.max_bias = max_bias
        self.map_bandwidth = map_bandwidth

    # -- fitting ---------------------------------------------------------------------------------
    def _config(self) -> Config:
        if self.features not in VARIANTS:
            raise FeatureError(f"unknown feature variant '{self.features}' (known: {', '.join(VARIANTS)})")
        e1, e2, bs, lr = PAPER_BEST[self.features]
        # None means "the paper's best"; any other value is the user's, checked here.
        for name, value, ok in (
            ("e1", self.e1, self.e1 is None or self.e1 >= 1),
            ("e2", self.e2, self.e2 is None or self.e2 >= 1),
            ("batch_size", self.batch_size, self.batch_size is None or self.batch_size >= 1),
            ("lr", self.lr, self.lr is None or 0 < self.lr < float("inf")),
            ("epochs", self.epochs, self.epochs >= 1),
            ("patience", self.patience, self.patience >= 0),
            ("val_fraction", self.val_fraction, 0 < self.val_fraction < 1),
            ("window", self.window, 0 < self.window < float("inf")),
            ("seed", self.seed, self.seed >= 0),
            ("corruption", self.corruption, 0 <= self.corruption <= 1),
            ("map_bandwidth", self.map_bandwidth, 0 < self.map_bandwidth <= 10),
        ):
            if not ok:
                raise FeatureError(f"EPSNoDe: {name} = {value} is out of its range")
        return Config(
            self.features,
            e1 if self.e1 is None else self.e1,
            e2 if self.e2 is None else self.e2,
            bs if self.batch_size is None else self.batch_size,
            lr if self.lr is None else self.lr,
            self.epochs,
            self.patience,
            self.val_fraction,
            self.window,
            self.seed,
            self.corruption,
            self.max_bias,
            self.map_bandwidth,
        )

    def fit(self, nominal: list[Recording] | Recording) -> EPSNoDe:
        recs = [nominal] if isinstance(nominal, Recording) else list(nominal)
        if not recs:
            raise FeatureError("fit needs at least one nominal recording")
        cfg = self._config()
        ids = recs[0].anchor_ids
        for rec in recs[1:]:
            if not np.array_equal(np.sort(rec.anchor_ids), np.sort(ids)):
                raise FeatureError("all nominal recordings must share the same anchors")
        vecs = [build_vectors(rec, window=cfg.window) for rec in recs]
        feats = Features(cfg.features, vecs[0].rows.shape[1]).fit(recs, vecs, cfg.seed)
        x = np.vstack([feats.transform(rec, v)[0] for rec, v in zip(recs, vecs, strict=True)])
        n = x.shape[1]
        if not n < cfg.e1 < cfg.e2:
            raise FeatureError(
                f"the autoencoder must be overcomplete: N < E1 < E2, got N={n}, E1={cfg.e1}, E2={cfg.e2}"
            )
        if len(x) < 10:
            raise FeatureError(f"only {len(x)} nominal vectors: too few to train on")
        rng = np.random.default_rng(cfg.seed)
        perm = rng.permutation(len(x))
        n_val = int(round(cfg.val_fraction * len(x)))
        train_idx, val_idx = perm[n_val:], perm[:n_val]
        mean = x[train_idx].mean(axis=0)
        scale = x[train_idx].std(axis=0)
        scale[scale < 1e-12] = 1.0  # a constant feature stays constant: do not divide by zero
        z = (x - mean) / scale
        torch.manual_seed(cfg.seed)
        model = Autoencoder(n, cfg.e1, cfg.e2)
        corrupt = None
        if cfg.corruption > 0:
            corrupt = nlos_corruption(feats, scale, cfg.corruption, cfg.max_bias)

        result = train(
            model,
            z[train_idx],
            z[val_idx],
            epochs=cfg.epochs,
            batch_size=cfg.batch_size,
            lr=cfg.lr,
            patience=cfg.patience,
            seed=cfg.seed,
            progress=self.progress,
            corrupt=corrupt,
        )
        self.config_, self.features_, self.model_, self.result_ = cfg, feats, model, result
        self.mean_, self.scale_ = mean, scale
        self.anchor_ids_ = np.array(ids)
        self.n_features_in_ = n
        self._cache_weights()
        # The novelty policy's calibration, on nominal vectors the weights never trained on: how
        # large each score gets on clean ones (q95), and how their excesses relate to a known
        # error - the same vectors with the training corruption (synthetic NLoS) added.
        held_out = x[val_idx] if len(val_idx) else x
        clean = self._policy_scores(*self.anchor_scores(held_out))
        g = torch.Generator().manual_seed(cfg.seed + 1)
        share = cfg.corruption if cfg.corruption > 0 else DEFAULT_CORRUPTION
        z_held = torch.as_tensor((held_out - mean) / scale, dtype=torch.float32)
        z_bad = nlos_corruption(feats, scale, share, cfg.max_bias)(z_held, g).numpy().astype(np.float64)
        cols = feats.range_columns
        injected = (z_bad[:, cols] - z_held.numpy()[:, cols]) * scale[cols]
        bad = self._policy_scores(*self.anchor_scores(z_bad * scale + mean))
        self.error_scales_ = calibrate_scores([c.ravel() for c in clean], [b.ravel() for b in bad], injected.ravel())
        # The nominal radio map (the ``map`` policy), where every nominal recording has ground truth.
        with_truth = all(rec.ground_truth is not None and len(rec.ground_truth) > 1 for rec in recs)
        self.radio_map_ = fit_radio_map(recs, bandwidth=cfg.map_bandwidth) if with_truth else None
        return self

    @property
    def default_policy(self) -> str:
        """The policy ``epsnode localize --model`` runs with this model: the composition that won
        across the tuning rooms (eval/docs/results.md), without the map where the model has none."""
        self._check_fitted()
        return "map+novelty-mix+gating" if self.radio_map_ is not None else "novelty-mix+gating"

    def _policy_scores(self, e: np.ndarray, block: np.ndarray) -> list[np.ndarray]:
        """The scores the error estimate is fitted on: e_i, and the block score where the block
        holds more than the range (for ``rng`` it is e_i again, standardised)."""
        return [e, block][: self._n_policy_scores]

    @property
    def _n_policy_scores(self) -> int:
        return 2 if self.features_.per_slot > 1 else 1

    def _cache_weights(self) -> None:
        # Inference in numpy: the same maths as the torch module, without its per-call overhead.
        layers = [m for m in self.model_.modules() if isinstance(m, torch.nn.Linear)]
        self._w = [
            (
                np.ascontiguousarray(lay.weight.detach().numpy().T, np.float32),
                np.ascontiguousarray(lay.bias.detach().numpy(), np.float32),
            )
            for lay in layers
        ]
        self._slope = float(self.model_.decoder[-1].negative_slope)

    # -- scoring ---------------------------------------------------------------------------------
    def _check_fitted(self) -> None:
        if not hasattr(self, "model_"):
            raise FeatureError("this EPSNoDe is not fitted yet: call fit() or load a model")

    def reconstruct_standardised(self, z: np.ndarray) -> np.ndarray:
        h = np.ascontiguousarray(z, np.float32)
        (w1, b1), (w2, b2), (w3, b3), (w4, b4) = self._w
        h = _dense(h, w1, b1, True)
        h = _dense(h, w2, b2, True)
        h = _dense(h, w3, b3, True)
        h = _dense(h, w4, b4, False)
        return np.where(h >= 0, h, self._slope * h)

    def anchor_errors(self, x: np.ndarray) -> np.ndarray:
        """Per-anchor range error estimates [m] for feature rows ``x`` (V, N): what the policy reads.

        Where the largest estimate of a row exceeds ``max_bias`` (the largest bias the network trained
        on), the row's other anchors are estimated again with that anchor's inputs replaced by the
        network's own reconstruction (``IMPUTE_STEPS`` times): scored as if it were missing, so its
        error no longer leaks into theirs. Its own estimate stays. Each row on its own, so the
        result does not depend on what else is scored with it.
        """
        return self._error_estimate(x, *self.anchor_scores(x))

    def _error_estimate(self, x: np.ndarray, e: np.ndarray, block: np.ndarray) -> np.ndarray:
        err = estimated_error(self.error_scales_, self._policy_scores(e, block))
        n_slots = self.features_.n_slots
        if n_slots < 2 or not len(err):
            return err
        worst = np.argmax(np.nan_to_num(err, nan=-1.0), axis=1)
        out = np.flatnonzero(err[np.arange(len(err)), worst] > self.config_.max_bias)
        if not len(out):
            return err
        z = (x[out] - self.mean_) / self.scale_
        missing = np.zeros(z.shape, bool)
        missing[np.arange(len(out))[:, None], np.array(self.features_.blocks())[worst[out]]] = True
        for _ in range(IMPUTE_STEPS):
            z = np.where(missing, self.reconstruct_standardised(z), z)
        rescored = self.anchor_scores(z * self.scale_ + self.mean_)
        again = estimated_error(self.error_scales_, self._policy_scores(*rescored))
        own = np.arange(n_slots)[None, :] == worst[out][:, None]
        err[out] = np.where(own, err[out], again)
        return err

    def anchor_scores(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per-anchor e_i = |y_hat_i - y_i| [m] and block scores for feature rows ``x`` (V, N)."""
        self._check_fitted()
        z = (x - self.mean_) / self.scale_
        diff = z - self.reconstruct_standardised(z)
        cols = self.features_.range_columns
        block = np.column_stack([np.sqrt(np.sum(diff[:, b] ** 2, axis=1)) for b in self.features_.blocks()])
        return np.abs(diff[:, cols] * self.scale_[cols]), block

    def held_out_errors(self, x: np.ndarray) -> np.ndarray:
        """Per-anchor |range - its reconstruction| [m] for feature rows ``x`` (V, N), each anchor
        with its own inputs left out: replaced by the network's reconstruction from the others'
        (``IMPUTE_STEPS`` times), so that an anchor is judged by what the other anchors say it should
        read, and its own error cannot pull its reconstruction towards itself."""
        self._check_fitted()
        z = (x - self.mean_) / self.scale_
        cols = self.features_.range_columns
        out = np.empty((len(x), len(cols)))
        for k, block in enumerate(self.features_.blocks()):
            zk = z.copy()
            for _ in range(IMPUTE_STEPS):
                zk[:, block] = self.reconstruct_standardised(zk)[:, block]
            out[:, k] = np.abs(z[:, cols[k]] - zk[:, cols[k]]) * self.scale_[cols[k]]
        return out

    def score_samples(self, x: np.ndarray) -> np.ndarray:
        """e_total for feature rows ``x``. Larger means more novel (scikit-learn's outlier detectors
        use the opposite sign; here the score is the paper's error)."""
        e, _ = self.anchor_scores(x)
        return np.sqrt(np.sum(e**2, axis=1))

    def score_recording(self, rec: Recording, held_out: bool = False) -> Scores:
        """Scores of every vector and of every range row of ``rec`` (with ``held_out``, also each
        row's :meth:`held_out_errors`: an anchor's reconstruction n_anchors x ``IMPUTE_STEPS`` times)."""
        self._check_fitted()
        if not np.array_equal(np.sort(rec.anchor_ids), np.sort(self.anchor_ids_)):
            raise FeatureError(
                f"the model knows anchors {self.anchor_ids_.tolist()}, the recording has {rec.anchor_ids.tolist()}"
            )
        # Vectors follow the recording's anchor order; the model's slots follow its training order.
        vec = build_vectors(rec, window=self.config_.window)
        slot_map = np.array([0]) if vec.mode == "links" else rec.anchor_index(self.anchor_ids_)
        vec_model = Vectors(vec.rows[:, slot_map], vec.age[:, slot_map], vec.owner, vec.slot_of_row, vec.mode)
        x, keep = self.features_.transform(rec, vec_model)
        n_v, n_s = vec.rows.shape
        anchor = np.full((n_v, n_s), np.nan)
        block = np.full((n_v, n_s), np.nan)
        error = np.full((n_v, n_s), np.nan)
        left_out = np.full((n_v, n_s), np.nan) if held_out else None
        if len(keep):
            e, b = self.anchor_scores(x)
            anchor[keep[:, None], slot_map[None, :]] = e
            block[keep[:, None], slot_map[None, :]] = b
            error[keep[:, None], slot_map[None, :]] = self._error_estimate(x, e, b)
            if held_out:
                left_out[keep[:, None], slot_map[None, :]] = self.held_out_errors(x)
        total = np.sqrt(np.sum(anchor**2, axis=1))
        owner = vec.owner
        ok = owner >= 0
        score = np.full(len(owner), np.nan)
        row_error = np.full(len(owner), np.nan)
        e_total = np.full(len(owner), np.nan)
        score[ok] = anchor[owner[ok], vec.slot_of_row[ok]]
        row_error[ok] = error[owner[ok], vec.slot_of_row[ok]]
        e_total[ok] = total[owner[ok]]
        row_held_out = None
        if held_out:
            row_held_out = np.full(len(owner), np.nan)
            row_held_out[ok] = left_out[owner[ok], vec.slot_of_row[ok]]
        return Scores(score, row_error, e_total, anchor, block, total, vec, row_held_out)

    def summary(self, name: str = "") -> str:
        """What ``epsnode info MODEL`` prints: the network, its training, and where its radio map knows."""
        self._check_fitted()
        cfg, r = self.config_, self.result_
        lines = [
            f"model {name}".rstrip(),
            f"  network       EPSNoDe_{cfg.features.upper()} N={self.n_features_in_} E1={cfg.e1} E2={cfg.e2}, "
            f"seed {cfg.seed}, {r.epochs} epochs (best {r.best_epoch + 1})",
            f"  anchors       {', '.join(str(a) for a in self.anchor_ids_)}",
            f"  policy        {self.default_policy}",
        ]
        m = self.radio_map_
        if m is None:
            return "\n".join([*lines, "  radio map     none (a nominal recording had no ground truth)"])
        nx, ny = m.bias.shape[1:]
        x1, y1 = m.origin + (np.array([nx, ny]) - 1) * m.spacing
        lines.append(
            f"  radio map     {nx} x {ny} cells of {m.spacing:g} m, x {m.origin[0]:.2f}..{x1:.2f} m, "
            f"y {m.origin[1]:.2f}..{y1:.2f} m"
        )
        if m.density is None:
            return "\n".join(lines)
        lines.append(
            f"  covered       {m.covered():.0%} of its area (every anchor >= {m.prior_ranges:g} training ranges "
            "near: the survey outweighs the prior)"
        )
        for k, a in enumerate(m.anchor_ids):
            lines.append(
                f"  anchor {a!s:<6} bias spread {np.sqrt(m.spread[k]) * 100:.1f} cm, largest correction "
                f"{np.abs(m.bias[k]).max() * 100:.1f} cm, covered {m.covered(k):.0%}"
            )
        return "\n".join(lines)

    # -- persistence -----------------------------------------------------------------------------
    def _payload(self) -> dict:
        feats = {k: (torch.as_tensor(v) if isinstance(v, np.ndarray) else v) for k, v in self.features_.state().items()}
        return {
            "config": asdict(self.config_),
            "state_dict": {k: v.detach().clone() for k, v in self.model_.state_dict().items()},
            "features": feats,
            "scaler": {"mean": torch.as_tensor(self.mean_), "scale": torch.as_tensor(self.scale_)},
            "anchor_ids": torch.as_tensor(self.anchor_ids_),
            "n_features": int(self.n_features_in_),
            "error_scales": [{"alpha": float(s.alpha), "offset": float(s.offset)} for s in self.error_scales_],
            "radio_map": None
            if self.radio_map_ is None
            else {k: torch.as_tensor(v) for k, v in self.radio_map_.state().items()},
            "training": {
                "epochs": self.result_.epochs,
                "best_epoch": self.result_.best_epoch,
                "val_loss": [float(v) for v in self.result_.val_loss],
            },
        }

    def save(self, path: str | os.PathLike) -> Path:
        """One file: weights, feature transform, scaler, config, format version and a checksum."""
        self._check_fitted()
        payload = self._payload()
        blob = {"format": MODEL_FORMAT, "version": MODEL_VERSION, "sha256": _digest(payload), **payload}
        with atomic_file(path, "wb") as f:
            torch.save(blob, f)
        return Path(path)

    @classmethod
    def load(cls, path: str | os.PathLike) -> EPSNoDe:
        """Load a model saved by :meth:`save`; refuse anything truncated, tampered or inconsistent."""
        path = Path(path)
        if not path.is_file():
            raise ModelError(f"{path}: no such model file")
        raw = path.read_bytes()
        try:
            blob = torch.load(io.BytesIO(raw), map_location="cpu", weights_only=True)
        except Exception as e:  # torch raises many kinds for damaged files; all mean the same to a user
            raise ModelError(
                f"{path.name}: not a readable epsnode model ({type(e).__name__}: {str(e).splitlines()[0][:120]})"
            ) from None
        if not isinstance(blob, dict) or blob.get("format") != MODEL_FORMAT:
            raise ModelError(f"{path.name}: not an epsnode model file")
        if blob.get("version") != MODEL_VERSION:
            raise ModelError(
                f"{path.name}: model format version {blob.get('version')!r}, this epsnode reads {MODEL_VERSION}"
            )
        payload = {k: v for k, v in blob.items() if k not in ("format", "version", "sha256")}
        try:
            digest = _digest(payload)
        except Exception:
            raise ModelError(f"{path.name}: the model's contents are malformed") from None
        if digest != blob.get("sha256"):
            raise ModelError(f"{path.name}: checksum mismatch: the file was modified after it was saved")
        try:
            return cls._from_payload(payload, path.name)
        except ModelError:
            raise
        except KeyError as e:
            raise ModelError(f"{path.name}: the model file lacks '{e.args[0]}' (saved by another epsnode?)") from None
        except (TypeError, RuntimeError, ValueError, AttributeError) as e:
            raise ModelError(
                f"{path.name}: config does not match the weights ({str(e).splitlines()[0][:160]})"
            ) from None

    @classmethod
    def _from_payload(cls, payload: dict, name: str) -> EPSNoDe:
        cfg = Config(**payload["config"])
        feats = Features.from_state(
            {k: (v.numpy() if isinstance(v, torch.Tensor) else v) for k, v in payload["features"].items()}
        )
        n = int(payload["n_features"])
        if feats.n_features != n:
            raise ModelError(f"{name}: the feature transform gives {feats.n_features} features, config says {n}")
        model = Autoencoder(n, cfg.e1, cfg.e2)
        model.load_state_dict(payload["state_dict"])
        det = cls(**asdict(cfg))  # Config's fields are the estimator's parameters, by name
        det.config_, det.features_, det.model_ = cfg, feats, model.eval()
        det.mean_ = payload["scaler"]["mean"].numpy()
        det.scale_ = payload["scaler"]["scale"].numpy()
        if len(det.mean_) != n or len(det.scale_) != n:
            raise ModelError(f"{name}: scaler has {len(det.mean_)} features, the model {n}")
        det.anchor_ids_ = payload["anchor_ids"].numpy()
        det.n_features_in_ = n
        det.error_scales_ = tuple(ScoreScale(float(s["alpha"]), float(s["offset"])) for s in payload["error_scales"])
        if len(det.error_scales_) != det._n_policy_scores:
            raise ModelError(f"{name}: {len(det.error_scales_)} error scales for the {cfg.features} variant's scores")
        rm = payload["radio_map"]
        det.radio_map_ = None if rm is None else RadioMap.from_state({k: v.numpy() for k, v in rm.items()})
        rm_ids = None if det.radio_map_ is None else np.sort(det.radio_map_.anchor_ids)
        if rm_ids is not None and not np.array_equal(rm_ids, np.sort(det.anchor_ids_)):
            raise ModelError(f"{name}: the radio map's anchors are not the model's")
        t = payload["training"]
        det.result_ = TrainResult(t["epochs"], t["best_epoch"], [], list(t["val_loss"]))
        det._cache_weights()
        return det


def _digest(payload: dict) -> str:
    """SHA-256 over the config (as canonical JSON) and every tensor's bytes, in key order."""
    h = hashlib.sha256()

    def walk(obj, prefix: str) -> None:
        if isinstance(obj, dict):
            for k in sorted(obj):
                walk(obj[k], f"{prefix}/{k}")
        elif isinstance(obj, torch.Tensor):
            h.update(prefix.encode())
            h.update(str(obj.dtype).encode() + str(tuple(obj.shape)).encode())
            h.update(obj.detach().contiguous().numpy().tobytes())
        else:
            h.update(prefix.encode())
            h.update(json.dumps(obj, sort_keys=True).encode())

    walk(payload, "")
    return h.hexdigest()
