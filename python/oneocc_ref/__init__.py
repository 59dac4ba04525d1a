"""PyTorch reference of the OneOcc network v1 (docs/network.md).

Public API:
- `oneocc_ref.config`: `Config`, `load_config(path)`, `preset(name)`, `ConfigError`.
- `oneocc_ref.tables`: `Tables.load(path)` (the `oneocc tables` file), `Tables.synthetic(cfg)`.
- `oneocc_ref.model`: `OneOcc(cfg, tables)`, `normalise(rgb8)`, `flosp_sample`, `parameter_counts`.
- `oneocc_ref.losses`: `total_loss(outputs, target, class_weights, tables, cfg)`,
  `class_weights_from_counts`, `downsample_labels`, the single losses.
- `oneocc_ref.export`: `export_weights`, `export_onnx`, `export_lift_decoder_onnx` and the CLI
  `python -m oneocc_ref.export`.
- `oneocc_ref.golden`: `python -m oneocc_ref.golden --out tests/data/net`.
"""

from .config import Config, ConfigError, load_config, preset  # noqa: F401
from .tables import Tables  # noqa: F401

__version__ = "0.1.0"
