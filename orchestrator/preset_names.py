"""The presets' names, apart from `orchestrator.config` so that the CLI's `--preset` option reads
them without loading the config model (as `orchestrator.tracker_names` does for trackers)."""

from __future__ import annotations

PRESETS: tuple[str, ...] = ("smoke", "quick", "td3", "paper")
"""Every preset, a TOML file each in `orchestrator/presets/`."""
DEFAULT_PRESET = "quick"
"""What a run gets with neither `--preset` nor a file that names one."""
