"""The WiFi VAE's torch network, for training (`offline.wifi_training`): the run time runs its
numpy twin (core.nn_infer.WifiVaeNet, equal within 1e-6) and imports no torch."""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from ipin_loc_nodes.core.wifi.vae import (
    LOGVAR_RANGE,
    LatentNeighbours,
    ScanPredictions,
    WifiModel,
    scan_predictions,
)


class WifiVae(nn.Module):
    """Encoder (input -> latent mean, log-variance), decoder (latent -> RSS logits), regressor
    (latent -> standardised x, y and floor logits). n_inputs: the encoder's input width
    (n_aps, or 2 n_aps with the heard mask)."""

    def __init__(self, n_aps: int, n_floors: int, latent_dim: int, hidden: int,
                 n_inputs: int | None = None) -> None:
        super().__init__()
        half = hidden // 2
        self.encoder = nn.Sequential(nn.Linear(n_inputs or n_aps, hidden), nn.ELU(),
                                     nn.Linear(hidden, half),
                                     nn.ELU(), nn.Linear(half, 2 * latent_dim))
        self.decoder = nn.Sequential(nn.Linear(latent_dim, half), nn.ELU(),
                                     nn.Linear(half, hidden), nn.ELU(), nn.Linear(hidden, n_aps))
        self.regressor = nn.Sequential(nn.Linear(latent_dim, half), nn.ELU(),
                                       nn.Linear(half, half), nn.ELU(),
                                       nn.Linear(half, 2 + n_floors))

    def encode(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mu, logvar = self.encoder(x).chunk(2, dim=-1)
        return mu, logvar.clamp(*LOGVAR_RANGE)

    def runtime_forward(self, x: torch.Tensor, eps: torch.Tensor
                        ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Everything the network computes at run time, for inputs x (N, n_inputs) and the
        fixed standard-normal latent samples eps (K, L): the latent means and log-variances
        (N, L) each, the regressor at the means (N, 2 + n_floors: standardised x, y and floor
        logits) and the regressor's standardised x, y at the K samples
        mu + exp(logvar / 2) eps (N, K, 2). The decoder is not used at run time. Its numpy
        twin: core.nn_infer.WifiVaeNet."""
        mu, logvar = self.encode(x)
        out = self.regressor(mu)
        z = mu[:, None] + torch.exp(0.5 * logvar)[:, None] * eps[None]  # (N, K, 2)
        return mu, logvar, out, self.regressor(z)[..., :2]


def weights_of(net: WifiVae) -> dict[str, np.ndarray]:
    """The network's state dict as numpy arrays (copies): what a `WifiModel` holds."""
    return {k: v.detach().cpu().numpy().copy() for k, v in net.state_dict().items()}


def torch_net(model: WifiModel) -> WifiVae:
    """The torch network of a model's weights (tests and evaluation: the run time does not)."""
    arch = model.meta['arch']
    net = WifiVae(arch['n_aps'], arch['n_floors'], arch['latent_dim'], arch['hidden'],
                  arch.get('n_inputs'))
    net.load_state_dict({k: torch.from_numpy(np.asarray(v)) for k, v in model.weights.items()})
    return net.eval()


def predict_scans(net: WifiVae, x: torch.Tensor, eps: torch.Tensor, xy_mean: np.ndarray,
                  xy_scale: float, neighbours: LatentNeighbours | None = None,
                  dbm: np.ndarray | None = None,
                  exclude: np.ndarray | None = None) -> ScanPredictions:
    """`scan_predictions` of the torch network's run-time forward (training: the run time
    computes the same with the numpy twin)."""
    if neighbours is not None:
        eps = eps[:0]  # the neighbours give the covariance: no latent samples needed
    with torch.inference_mode():
        outputs = [t.numpy() for t in net.runtime_forward(x, eps)]
    return scan_predictions(*outputs, xy_mean, xy_scale, neighbours, dbm, exclude)
