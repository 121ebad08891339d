"""The paper's overcomplete autoencoder and its training loop (torch, CPU)."""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn
from tqdm import tqdm


class Autoencoder(nn.Module):
    """Encoder N -> E1 -> E2 (ReLU), decoder E2 -> D1 -> N (ReLU, then LeakyReLU); D1 = E1, N < E1 < E2.

    The latent space E2 is larger than the input: the model is *meant* to fit the nominal map
    closely (the paper's deliberate overfitting), so that anything new reconstructs badly.
    """

    def __init__(self, n: int, e1: int, e2: int, negative_slope: float = 0.01):
        super().__init__()
        self.encoder = nn.Sequential(nn.Linear(n, e1), nn.ReLU(), nn.Linear(e1, e2), nn.ReLU())
        self.decoder = nn.Sequential(nn.Linear(e2, e1), nn.ReLU(), nn.Linear(e1, n), nn.LeakyReLU(negative_slope))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.decoder(self.encoder(x))


@dataclass
class TrainResult:
    epochs: int  # epochs run
    best_epoch: int
    train_loss: list[float]
    val_loss: list[float]

    @property
    def best_val_loss(self) -> float:
        return self.val_loss[self.best_epoch]


def train(
    model: Autoencoder,
    x_train: np.ndarray,
    x_val: np.ndarray,
    *,
    epochs: int,
    batch_size: int,
    lr: float,
    patience: int,
    seed: int,
    progress: bool = False,
    corrupt=None,
) -> TrainResult:
    """MSE + Adam, mini-batches shuffled by a seeded generator, early stopping on the validation loss.

    ``corrupt(x, generator) -> x'``, if given, corrupts each input batch (and the validation set,
    once) while the target stays the clean vector: a denoising autoencoder. The weights of the best
    validation epoch are restored at the end.
    """
    g = torch.Generator().manual_seed(seed)
    xt = torch.as_tensor(x_train, dtype=torch.float32)
    xv = torch.as_tensor(x_val, dtype=torch.float32)
    xv_in = corrupt(xv, g) if corrupt is not None and len(xv) else xv
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    loss_fn = nn.MSELoss()
    best, best_state, since = np.inf, copy.deepcopy(model.state_dict()), 0
    train_hist, val_hist = [], []
    bar = tqdm(range(epochs), desc="training", unit="epoch", disable=None if progress else True, leave=False)
    for _ in bar:
        model.train()
        perm = torch.randperm(len(xt), generator=g)
        total = 0.0
        for i in range(0, len(xt), batch_size):
            xb = xt[perm[i : i + batch_size]]
            opt.zero_grad()
            loss = loss_fn(model(corrupt(xb, g) if corrupt is not None else xb), xb)
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(xb)
        model.eval()
        with torch.no_grad():
            val = float(loss_fn(model(xv_in), xv)) if len(xv) else total / len(xt)
        train_hist.append(total / len(xt))
        val_hist.append(val)
        bar.set_postfix(val=f"{val:.4g}")
        if val < best - 1e-7:
            best, best_state, since = val, copy.deepcopy(model.state_dict()), 0
        else:
            since += 1
            if since >= patience:
                break
    model.load_state_dict(best_state)
    return TrainResult(len(val_hist), int(np.argmin(val_hist)), train_hist, val_hist)
