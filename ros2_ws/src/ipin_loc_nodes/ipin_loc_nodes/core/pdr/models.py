"""Network architectures of the deep PDR (kept apart from windowing, training and prediction).

Step-label models (the paper's scheme, `labels` 'steps' | 'constant') map a batch of windows
to (displacement (B, 2), activity logits (B, 2)):
- `PdrCnn`: 3 convolutions, 2 max-pools, 2 dropouts, a fully connected layer, two heads
  (Antsfeld et al.); 1-D over a raw window (B, C, n) or 2-D over recurrence plots (B, C, n, n).
- `PdrBiLstm`: a bidirectional LSTM over the raw window's time axis, same heads.

The segment model (`labels` 'segments', `SegmentPdrNet`) is trained through the sum of its
displacements over each landmark-to-landmark segment (offline.pdr_training). Its raw heads,
each bounded and zero at initialisation so that training starts from the classic PDR:
- `gain`: log of a gain on the Weinberg step length of the window (output 'gain'), or the
  stride length itself (output 'direct', through a sigmoid);
- `angle`: the walking direction relative to the tracked phone heading (how the phone is held);
- `correction`: a heading correction from a causal history of per-stride heading cues
  (`core.pdr.features.HEADING_HISTORY`), the magnetic disturbance the tracked heading carries;
- `activity`: walking / still logits.
"""

from __future__ import annotations

import torch
from torch import nn

ARCHS = ('cnn', 'bilstm')
INPUTS = ('raw', 'rp')
OUTPUTS = ('gain', 'direct')


class PdrCnn(nn.Module):
    def __init__(self, in_channels: int, n_samples: int, two_d: bool = False,
                 width: int = 32, hidden: int = 64, dropout: float = 0.3) -> None:
        super().__init__()
        conv = nn.Conv2d if two_d else nn.Conv1d
        pool = nn.MaxPool2d if two_d else nn.MaxPool1d
        k = 3 if two_d else 5
        c2d = 16 if two_d else width  # 2-D maps are n x n: keep them narrow for CPU speed
        self.features = nn.Sequential(
            conv(in_channels, c2d, k, padding=k // 2), nn.ReLU(), pool(2),
            conv(c2d, 2 * c2d, k, padding=k // 2), nn.ReLU(), pool(2),
            conv(2 * c2d, 2 * c2d, k, padding=k // 2), nn.ReLU(),
            nn.Dropout(dropout),
        )
        side = n_samples // 4
        flat = 2 * c2d * (side * side if two_d else side)
        self.fc = nn.Sequential(nn.Flatten(), nn.Linear(flat, hidden), nn.ReLU(),
                                nn.Dropout(dropout))
        self.disp = nn.Linear(hidden, 2)
        self.activity = nn.Linear(hidden, 2)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = self.fc(self.features(x))
        return self.disp(h), self.activity(h)


class PdrBiLstm(nn.Module):
    def __init__(self, in_channels: int, hidden: int = 48, dropout: float = 0.3) -> None:
        super().__init__()
        self.lstm = nn.LSTM(in_channels, hidden, batch_first=True, bidirectional=True)
        self.drop = nn.Dropout(dropout)
        self.fc = nn.Sequential(nn.Linear(4 * hidden, hidden), nn.ReLU(), nn.Dropout(dropout))
        self.disp = nn.Linear(hidden, 2)
        self.activity = nn.Linear(hidden, 2)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out, _ = self.lstm(x.transpose(1, 2))  # (B, n, 2 * hidden)
        # Mean over time plus the last step: the stride at the window's end matters most.
        h = self.fc(self.drop(torch.cat([out.mean(dim=1), out[:, -1]], dim=1)))
        return self.disp(h), self.activity(h)


def build_model(arch: str, input_kind: str, in_channels: int, n_samples: int) -> nn.Module:
    if arch not in ARCHS:
        raise ValueError(f'PDR arch must be one of {ARCHS}, got {arch!r}')
    if input_kind not in INPUTS:
        raise ValueError(f'PDR input must be one of {INPUTS}, got {input_kind!r}')
    if arch == 'bilstm':
        if input_kind != 'raw':
            raise ValueError('the BiLSTM PDR takes raw windows only (input="raw")')
        return PdrBiLstm(in_channels)
    return PdrCnn(in_channels, n_samples, two_d=input_kind == 'rp')


class SegmentPdrNet(nn.Module):
    """The segment-trained deep PDR: a window body (1-D CNN or BiLSTM over the heading-frame
    window), the window's side scalars, and an optional heading-history branch. `forward`
    returns the raw heads (gain, angle, correction (B,) each; activity logits (B, 2));
    `core.pdr.predictor.segment_outputs` turns them into a displacement."""

    def __init__(self, arch: str, in_channels: int, n_samples: int, n_side: int,
                 history_shape: tuple[int, int] | None = None, hidden: int = 64,
                 dropout: float = 0.2) -> None:
        super().__init__()
        self.arch = arch
        if arch == 'cnn':
            self.body = nn.Sequential(
                nn.Conv1d(in_channels, 32, 5, padding=2), nn.ReLU(), nn.MaxPool1d(2),
                nn.Conv1d(32, 64, 5, padding=2), nn.ReLU(), nn.MaxPool1d(2),
                nn.Conv1d(64, 64, 5, padding=2), nn.ReLU(), nn.Flatten())
            flat = 64 * (n_samples // 4)
        elif arch == 'bilstm':
            self.lstm = nn.LSTM(in_channels, 48, batch_first=True, bidirectional=True)
            flat = 4 * 48
        else:
            raise ValueError(f'PDR arch must be one of {ARCHS}, got {arch!r}')
        self.drop = nn.Dropout(dropout)
        self.fc = nn.Sequential(nn.Linear(flat + n_side, hidden), nn.ReLU())
        self.gain = nn.Linear(hidden, 1)
        self.angle = nn.Linear(hidden, 1)
        self.activity = nn.Linear(hidden, 2)
        self.history = None
        if history_shape is not None:
            n_hist = history_shape[0] * history_shape[1]
            self.history = nn.Sequential(nn.Flatten(), nn.Linear(n_hist, 32), nn.Tanh(),
                                         nn.Linear(32, 1))
            nn.init.zeros_(self.history[-1].weight)
            nn.init.zeros_(self.history[-1].bias)
        for head in (self.gain, self.angle):
            nn.init.zeros_(head.weight)
            nn.init.zeros_(head.bias)

    def embed(self, x: torch.Tensor) -> torch.Tensor:
        if self.arch == 'cnn':
            return self.body(x)
        out, _ = self.lstm(x.transpose(1, 2))  # (B, n, 2 * 48)
        return torch.cat([out.mean(dim=1), out[:, -1]], dim=1)

    def forward(self, x: torch.Tensor, side: torch.Tensor, history: torch.Tensor | None = None
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        h = self.fc(torch.cat([self.drop(self.embed(x)), side], dim=1))
        h = self.drop(h)
        if self.history is not None and history is not None:
            corr = self.history(history)[:, 0]
        else:
            corr = torch.zeros(len(x), dtype=x.dtype)
        return self.gain(h)[:, 0], self.angle(h)[:, 0], corr, self.activity(h)


def build_segment_model(arch: str, in_channels: int, n_samples: int, n_side: int,
                        history_shape: tuple[int, int] | None) -> SegmentPdrNet:
    return SegmentPdrNet(arch, in_channels, n_samples, n_side,
                         tuple(history_shape) if history_shape else None)
