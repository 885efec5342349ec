"""Configuration files shipped with the package (the embedded default is default.yaml)."""
