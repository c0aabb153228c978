"""rerun-sdk logging: the entity table and blueprint, batch and live logging, the native batch writer."""
