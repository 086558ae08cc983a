"""Shared fixtures: the built-in config and helpers to write variants."""

from __future__ import annotations

import copy

import pytest
import yaml

from calib.config import default_config_text, load_config, parse_config


@pytest.fixture(scope="session")
def default_config():
    return load_config()


@pytest.fixture()
def default_data():
    """The built-in default as a mutable dict (fresh per test)."""
    return copy.deepcopy(yaml.safe_load(default_config_text()))


@pytest.fixture()
def write_config(tmp_path):
    """Write a config dict (or raw text) to a temp YAML file, return its path."""

    def _write(data, name="vehicle.yaml"):
        path = tmp_path / name
        path.write_text(data if isinstance(data, str) else yaml.safe_dump(data, sort_keys=False))
        return path

    return _write


def config_with(data, **changes):
    """Copy of config data with dotted-path changes, e.g. {'controller.R': 2}."""
    data = copy.deepcopy(data)
    for dotted, value in changes.items():
        node = data
        *head, last = dotted.split(".")
        for key in head:
            node = node[key]
        node[last] = value
    return parse_config(data)
