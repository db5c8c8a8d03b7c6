"""Thin Hydra entry points: parse config, build objects, call the parts."""
