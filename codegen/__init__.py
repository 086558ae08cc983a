"""Code generation: turns a map dataset into C sources and a JSON sidecar.

Knows nothing about control theory: it receives named arrays and scalars
(``calib.sweep.map_dataset``), serialises them deterministically, hashes
them and renders the Jinja2 templates of ``templates/``.
"""
