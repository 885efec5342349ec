"""redimu-gcs: redundant-IMU GPS/INS attitude estimation for the ground station."""

import os

# rerun-sdk warns on stderr at every FileSink opened without a footer, which sinks/rrd_file.py
# adds at close; its logging reads RUST_LOG once, when rerun is imported. A RUST_LOG of the
# user's own is left as it is.
os.environ.setdefault("RUST_LOG", "warn,re_log_encoding::rrd::file_sink=error")

__version__ = "0.1.0"
