"""Zenoh link helpers: session config, key expressions and validated payload codecs."""
