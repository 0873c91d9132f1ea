"""Robots as data: descriptions (TOML) and their loading from MJCF or URDF."""
