"""`redimu-gcs report PATH`: the paper's Tables 4-6 against the recording's reference."""

from __future__ import annotations

from dataclasses import replace

from redimu_gcs.cli.arguments import parse_window, window_from_start
from redimu_gcs.cli.calibrate import auto_noise_config
from redimu_gcs.cli.summary import recording_summary
from redimu_gcs.pipeline.configuration import load_config
from redimu_gcs.pipeline.paper_tables import format_tables, paper_tables
from redimu_gcs.pipeline.recording_profile import profile_config
from redimu_gcs.pipeline.recordings import read_recording


def cmd_report(args) -> int:
    config = load_config(args.config)
    window = parse_window(args.window)
    rec = read_recording(args.path)
    print(recording_summary(rec))
    config = profile_config(rec, config, args.config)
    if getattr(args, "auto_noise", False):
        config = auto_noise_config(rec, config)
    print()
    tables = paper_tables(rec, config, window_from_start(window, rec))
    print(format_tables(replace(tables, window=window)))  # shown as given: from the start
    return 0


