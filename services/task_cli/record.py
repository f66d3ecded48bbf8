"""``ibvs record``'s modules under one name (what plots, the demo and the benchmarks import).

- :mod:`services.task_cli.recorder`: the recorder (Foxglove-decodable by default, ``raw`` msgpack);
- :mod:`services.task_cli.mcap_reader`: reading either kind back, salvage of a file cut short;
- :mod:`services.task_cli.csv_export`: one CSV per channel;
- :mod:`services.foxglove.convert`: wire models -> Foxglove channels (shared with ``ibvs foxglove``).
"""

from __future__ import annotations

from services.foxglove.convert import ACCEPTED_SUFFIX, IMAGE_SUFFIX, MODELS_BY_NAME
from services.task_cli.csv_export import export_csv, flatten, rows_of
from services.task_cli.mcap_reader import Entry, Recording, read_recording
from services.task_cli.recorder import (
    METADATA_NAME,
    RAW_MESSAGE_ENCODING,
    ImagePolicy,
    Recorder,
    RecordStats,
    recorded_models,
)

__all__ = ["ACCEPTED_SUFFIX", "IMAGE_SUFFIX", "MODELS_BY_NAME", "METADATA_NAME", "RAW_MESSAGE_ENCODING",
           "Entry", "Recording", "read_recording", "ImagePolicy", "Recorder", "RecordStats",
           "recorded_models", "export_csv", "flatten", "rows_of"]
