"""Experiments as data: paired-seed comparisons declared in TOML, run over a content-addressed run store."""
