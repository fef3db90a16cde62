"""Datasets on disk (synthetic or real) and the loaders that read them."""
