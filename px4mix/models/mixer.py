"""ModelMixer: a fitted mixer artifact in the simulator's / MAVLink vehicle's mixer slot (px4mix.mixing.Mixer)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from px4mix.errors import ConfigError
from px4mix.features import compute_features
from px4mix.mixing import MixerState
from px4mix.models.artifact import MixerArtifact, forward, load_artifact


class ModelMixer:
    """Computes the model's features from a MixerState exactly as offline fitting does, then the float model."""

    def __init__(self, artifact_or_dir: MixerArtifact | str | Path, clip: bool = True):
        self.artifact = artifact_or_dir if isinstance(artifact_or_dir, MixerArtifact) else load_artifact(artifact_or_dir)
        self.n_motors = self.artifact.n_motors
        self.name = f"model:{self.artifact.meta.get('name', self.artifact.kind)}"
        self.clip = clip
        self._features = self.artifact.features

    def reset(self) -> None:
        """Stateless: nothing to clear."""

    def mix(self, wrench_sp: np.ndarray, state: MixerState) -> np.ndarray:
        u = np.asarray(wrench_sp, dtype=float).reshape(1, 4)
        x = compute_features(self._features, state.as_arrays()) if self._features else None
        if x is not None and not np.all(np.isfinite(x)):
            bad = [n for n, v in zip(self._features, x[0]) if not np.isfinite(v)]
            raise ConfigError(f"{self.name}: state gives non-finite features {bad}")
        return forward(self.artifact, u, x, clip=self.clip)[0]
