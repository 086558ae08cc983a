"""Code generation: turns a map dataset into C sources and a JSON sidecar.

Knows nothing about control theory: it receives a map dataset
(:class:`calib.map_dataset.MapDataset`), serialises it deterministically,
hashes it and renders the Jinja2 templates of ``templates/``; it also reads
a sidecar back (:func:`codegen.sidecar.load_sidecar`, the only reader).
"""
