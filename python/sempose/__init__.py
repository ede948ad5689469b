"""SEMPose: a single end-to-end network for multi-object 6D pose estimation.

Subpackages and modules (one concept each):

- :mod:`sempose.geometry` / :mod:`sempose.geometry_torch`: rotation (6D, quaternion) and
  translation coders, numpy (Rust core) and differentiable torch versions.
- :mod:`sempose.metrics`: ADD, ADD-S, MSSD, MSPD, rotation/translation errors, AUC.
- :mod:`sempose.data`: BOP dataset reader/writer, results CSV, torch datasets.
- :mod:`sempose.evaluation`: BOP-style matching and reports (``sempose eval``).
- :mod:`sempose.synth`: the embedded synthetic data generator (``sempose synth``).
- :mod:`sempose.labels`: visibility maps and positive-sample assignment (``sempose preprocess``).
- :mod:`sempose.model`: the network, losses and post-processing.
- :mod:`sempose.train`: training loop (``sempose train``); :mod:`sempose.predict`: inference.

Conventions (docs/design.md, Conventions): millimetres at every file boundary,
``x_cam = R @ x_model + t``, 6D rotation = first two columns of R, quaternions ``(w, x, y, z)``.
The layers and the data flow from BOP files to the metrics are in docs/design.md as well.
"""

from sempose.errors import ConfigError, DatasetError, InvalidInputError

__version__ = "0.1.0"
__all__ = ["ConfigError", "DatasetError", "InvalidInputError", "__version__"]
