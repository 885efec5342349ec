"""redimu-gcs: redundant-IMU GPS/INS attitude estimation for the ground station."""
__version__ = "0.1.0"
