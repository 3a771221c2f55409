"""The trackers' names, apart from `orchestrator.tracking` so that the config (a leaf of the
package) and the CLI's `--tracker` option read them without loading the progress protocol or
any tracker."""

from __future__ import annotations

from typing import Literal, get_args

TrackerName = Literal["tensorboard", "mlflow"]
TRACKER_NAMES: tuple[str, ...] = get_args(TrackerName)
